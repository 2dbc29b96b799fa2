"""Simulated patients and devices: the forward model of the EJAEM (patient) and the virtual Arduino."""
