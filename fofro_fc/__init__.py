"""FOFRO flight controller: reference generation, STSMC, control allocation, onboard loop."""

__version__ = "0.1.0"
