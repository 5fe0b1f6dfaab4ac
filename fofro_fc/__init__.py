"""FOFRO flight controller: reference generation, STSMC, control allocation, onboard loop."""
