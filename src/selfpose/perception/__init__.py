"""Perception (paper III-B.1, III-B.2): segmentation with centre voting, auto-encoders, codebooks."""
