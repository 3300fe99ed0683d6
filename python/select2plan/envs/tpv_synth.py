"""Moved to :mod:`select2plan.envs.tpv` (split by concern: camera, raster, scene, ground truth,
generation); this old path re-exports its names. ``RobotPose`` is the deprecated name of
:class:`~select2plan.envs.tpv.state.FloorPose`."""

from select2plan.envs.tpv.camera import PinholeCamera, apply_homography
from select2plan.envs.tpv.frame import TPVFrame
from select2plan.envs.tpv.generate import (
    generate_frames,
    generate_scene,
    generate_scenes,
    sample_frame,
)
from select2plan.envs.tpv.geometry import points_in_polygon, polygon_area, segment_distances
from select2plan.envs.tpv.groundtruth import GroundTruth, plan_keypoint_path
from select2plan.envs.tpv.raster import ROBOT_MARKER_DICT, ROBOT_MARKER_ID, Materials
from select2plan.envs.tpv.scene import Cuboid, Obstacle, TPVScene
from select2plan.envs.tpv.state import FloorPose, GoalState, RobotPose, RobotState

__all__ = ["ROBOT_MARKER_DICT", "ROBOT_MARKER_ID", "Cuboid", "FloorPose", "GoalState",
           "GroundTruth", "Materials", "Obstacle", "PinholeCamera", "RobotPose", "RobotState",
           "TPVFrame", "TPVScene", "apply_homography", "generate_frames", "generate_scene",
           "generate_scenes", "plan_keypoint_path", "points_in_polygon", "polygon_area",
           "sample_frame", "segment_distances"]
