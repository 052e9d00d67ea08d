"""Data shipped with mhtrack: the lighting classifier's model (read through importlib.resources)."""
