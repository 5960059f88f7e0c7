"""Interaction (paper III-D): precomputed grasps, pushes, motion planning and grasp-and-place."""
