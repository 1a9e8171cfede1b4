"""Synthetic tabletop captures with exact ground truth (CPU ray caster, capture-bag writer)."""
