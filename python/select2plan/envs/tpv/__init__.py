"""The synthetic third-person (CCTV) world, split by concern, with ground truth.

- :mod:`.geometry`: planar floor geometry (polygons, segments); :mod:`.camera`: the pinhole
  camera and the floor homographies;
- :mod:`.state`: the robot on the floor (:class:`FloorPose`, metres) and in the image
  (:class:`RobotState`), the goal (:class:`GoalState`); :mod:`.frame`: :class:`TPVFrame`;
- :mod:`.raster`: the z-buffer rasteriser, faces, shading, textures, the robot's marker;
- :mod:`.scene`: furniture (:class:`Cuboid`, :class:`Obstacle`) and :class:`TPVScene`;
- :mod:`.groundtruth`: :func:`plan_keypoint_path` and :class:`GroundTruth`;
- :mod:`.generate`: seeded rooms, cameras and frames (:func:`generate_frames`);
- :mod:`.closed_loop`: plan, track, re-plan (:func:`run_closed_loop`);
- :mod:`.export`: a synthetic frame -> a TPV dataset record (:mod:`select2plan.datasets.tpv`).

Names resolve lazily (``select2plan.envs.tpv.TPVScene`` imports :mod:`.scene` on first use).
"""

from __future__ import annotations

from select2plan._lazy import lazy_attributes

_LAZY = {
    "FloatArray": "geometry",
    "points_in_polygon": "geometry",
    "polygon_area": "geometry",
    "segment_distances": "geometry",
    "PinholeCamera": "camera",
    "apply_homography": "camera",
    "FloorPose": "state",
    "GoalState": "state",
    "RobotPose": "state",
    "RobotState": "state",
    "TPVFrame": "frame",
    "ROBOT_MARKER_DICT": "raster",
    "ROBOT_MARKER_ID": "raster",
    "Materials": "raster",
    "Cuboid": "scene",
    "Obstacle": "scene",
    "TPVScene": "scene",
    "FloorGeometry": "groundtruth",
    "GroundTruth": "groundtruth",
    "NEIGHBOUR_RINGS": "groundtruth",
    "NoValidPairError": "generate",
    "plan_keypoint_path": "groundtruth",
    "generate_frames": "generate",
    "generate_scene": "generate",
    "generate_scenes": "generate",
    "sample_frame": "generate",
    "ClosedLoopRun": "closed_loop",
    "Localise": "closed_loop",
    "PlanStep": "closed_loop",
    "draw_closed_loop": "closed_loop",
    "frame_input": "closed_loop",
    "oracle_planner": "closed_loop",
    "run_closed_loop": "closed_loop",
    "dataset_frame": "export",
}

__all__ = sorted(_LAZY)

__getattr__, __dir__ = lazy_attributes(__name__, _LAZY, globals())
