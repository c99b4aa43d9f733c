"""Planner: occupancy grid, frontiers, behaviour state machine, path and velocity (method §7-9)."""
