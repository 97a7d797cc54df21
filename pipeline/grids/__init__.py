"""Theoretical grids, pure: what a grid covers (scenes and scene files) and its computation as a dataset."""
