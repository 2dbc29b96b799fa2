"""The estimator service: the full muscle model, live, for every bed of a ward or a shard (README.md)."""
