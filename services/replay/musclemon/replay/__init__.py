"""The replay service: publishes recorded MCAP files into the bus again, on their recorded schedule."""
