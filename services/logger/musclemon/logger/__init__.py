"""The logger service: every stream of a ward into MCAP files, gaps recovered or recorded (README.md)."""
