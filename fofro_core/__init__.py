"""The shared core of FOFRO: frames, quaternions, the airframe, flight modes, the MAVLink link
and codec, constants and command-line helpers. Everything above imports it; it imports nothing
of the project."""

__version__ = "0.1.0"
