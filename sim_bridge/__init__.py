"""The simulated FOFRO plant and its MAVLink link to the flight controller."""
