"""Grasp candidates: poses in the mesh frame, grasp files, and the antipodal sampler."""

from mjdefgrasp.grasps.io import load_grasps, save_grasps
from mjdefgrasp.grasps.pose import GraspSet, matrix_to_pose, pose_to_matrix, transform_poses
from mjdefgrasp.grasps.sampler import SamplerConfig, sample_antipodal

__all__ = [
    "GraspSet",
    "SamplerConfig",
    "load_grasps",
    "matrix_to_pose",
    "pose_to_matrix",
    "sample_antipodal",
    "save_grasps",
    "transform_poses",
]
