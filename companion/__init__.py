"""uavdc companion: UAV data collection from ground sensor nodes under dynamic jamming."""

__version__ = "0.1.0"
