"""The estimator service: the full muscle model, live, for every bed of a ward or a shard.

Command, flags and keys: services/estimator/README.md.
"""
