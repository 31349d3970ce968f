"""The runtime: fixed-rate loop, clocks, controllers, trajectories, safety, MCAP logging, analysis."""
__version__ = "0.1.0"
