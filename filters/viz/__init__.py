"""Figures: the shared matplotlib set-up and slices of a value function."""
