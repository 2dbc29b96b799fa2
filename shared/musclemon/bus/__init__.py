"""Zenoh plumbing shared by every service: command-line flags, configuration layering, sessions."""
