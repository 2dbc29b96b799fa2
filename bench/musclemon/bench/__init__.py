"""musclemon's benchmarks (`musclemon bench ...`): each measures one service or the model against a
baseline in the same run; results go to docs/benchmarks.md.
"""
