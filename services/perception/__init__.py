"""Perception: tile pyramid, encoders, hierarchical saliency fusion, direction, visibility (method §1-4)."""
