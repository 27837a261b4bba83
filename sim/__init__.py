"""Simulator: JSBSim multirotor plant, sensors, environment, PX4 simulator link, launcher."""
