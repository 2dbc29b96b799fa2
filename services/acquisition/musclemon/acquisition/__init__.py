"""Acquisition service: the bedside Arduino over serial onto the bus (README.md in this folder)."""
