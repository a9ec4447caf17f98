"""Analysis of a batch: observations (pose, velocities, wheel spin and contact, ground
heights) and the plots of a run (speed, path)."""
