"""The flight controller's reference, STSMC and allocation for N vehicles at once.

Each module mirrors its scalar counterpart in :mod:`fofro_fc` (``reference``, ``control``,
``allocation``) with numpy operations over a last axis of vehicles, in the same operation
order, so that every vehicle of a batch computes exactly what the scalar controller would
(see :mod:`fofro_core.soa`). Used by ``fofro campaign``; the onboard 1 kHz loop stays scalar.
"""
