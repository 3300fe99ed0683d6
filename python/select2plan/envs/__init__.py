"""Environments: the synthetic TPV (CCTV) world and the TPV dataset format.

Names are imported lazily (``select2plan.envs.TPVScene`` loads ``tpv.scene`` on first use), so
that adapters with heavy optional dependencies can live next to them without slowing imports.
"""

from __future__ import annotations

from select2plan._lazy import lazy_attributes

_LAZY = {
    # synthetic world (envs/tpv/); RobotPose is the deprecated name of FloorPose (metres)
    "ROBOT_MARKER_DICT": "tpv.raster",
    "ROBOT_MARKER_ID": "tpv.raster",
    "Cuboid": "tpv.scene",
    "Materials": "tpv.raster",
    "apply_homography": "tpv.camera",
    "sample_frame": "tpv.generate",
    "FloorPose": "tpv.state",
    "GoalState": "tpv.state",
    "GroundTruth": "tpv.groundtruth",
    "Obstacle": "tpv.scene",
    "PinholeCamera": "tpv.camera",
    "RobotPose": "tpv.state",
    "RobotState": "tpv.state",
    "TPVFrame": "tpv.frame",
    "TPVScene": "tpv.scene",
    "generate_frames": "tpv.generate",
    "generate_scene": "tpv.generate",
    "generate_scenes": "tpv.generate",
    "plan_keypoint_path": "tpv.groundtruth",
    # first person
    "AgentState": "fpv.base",
    "CommandSet": "fpv.commands",
    "EpisodeSpec": "fpv.base",
    "FPVEnvError": "fpv.base",
    "FPVEnvironment": "fpv.base",
    "ObjectInfo": "fpv.base",
    "Observation": "fpv.base",
    "OfflineFPVEnv": "fpv.offline",
    "AI2ThorEnv": "fpv.ai2thor",
    # closed loop (oracle_planner is deprecated: planners.oracles.OracleTPVPlanner)
    "ClosedLoopRun": "tpv.closed_loop",
    "Localise": "tpv.closed_loop",
    "PlanStep": "tpv.closed_loop",
    "draw_closed_loop": "tpv.closed_loop",
    "oracle_planner": "tpv.closed_loop",
    "run_closed_loop": "tpv.closed_loop",
    # dataset format (moved to select2plan.datasets.tpv; re-exported by envs/tpv_dataset.py)
    "FORMAT_NAME": "tpv_dataset",
    "FORMAT_VERSION": "tpv_dataset",
    "KeypointParams": "tpv_dataset",
    "TPVDataset": "tpv_dataset",
    "TPVDatasetError": "tpv_dataset",
    "TPVDatasetWriter": "tpv_dataset",
    "TPVGoal": "tpv_dataset",
    "TPVRobot": "tpv_dataset",
    "TPVRecord": "tpv_dataset",
    "load_tpv_dataset": "tpv_dataset",
    "write_tpv_dataset": "tpv_dataset",
}

__all__ = sorted(_LAZY)

__getattr__, __dir__ = lazy_attributes(__name__, _LAZY, globals())
