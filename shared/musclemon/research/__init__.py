"""Commands for researchers: offline estimation, simulated trials, the model's curves, comparison and
inspection of recordings.
"""
