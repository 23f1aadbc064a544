"""Closed-loop evaluation in simulation: conditions, the episode loop, env workers."""
