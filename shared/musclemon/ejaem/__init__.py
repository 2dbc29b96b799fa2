"""The elbow joint angle estimation model (EJAEM): force → band length → elbow angle (paper §2.2)."""
