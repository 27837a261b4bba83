"""Monocular vision library: camera models, features, PTAM-style tracking and mapping."""
