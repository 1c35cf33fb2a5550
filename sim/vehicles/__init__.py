"""The simulated vehicles: each a pure right-hand side and a profile."""
