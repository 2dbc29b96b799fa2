"""The logger service: every stream of a ward into MCAP files, gaps recovered or recorded.

Command, flags and keys: services/logger/README.md.
"""
