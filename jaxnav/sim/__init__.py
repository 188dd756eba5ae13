"""Simulation: the forest, the LiDAR, the quadrotor model and its controller."""
