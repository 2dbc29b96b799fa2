"""Acquisition service: the bedside Arduino over serial onto the bus (services/acquisition/README.md)."""
