"""Optimisation of the object branch: per-view pose deltas and the staged joint refinement."""
