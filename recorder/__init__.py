"""Scenarios, roads, the truth simulation, sensors and the MCAP writer."""
