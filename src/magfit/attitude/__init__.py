"""Attitude: tilt-compensated heading, static detection, the Earth field, inertial alignment."""
