"""Pose estimation: PoseRBPF, SDF fields and refinement, pose evaluation, initialization and tracking."""
