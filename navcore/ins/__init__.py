"""Inertial navigation: WGS84 earth model, rotations, strapdown mechanization, alignment, units."""
