"""Environments: the synthetic TPV (CCTV) world and the TPV dataset format.

Names are imported lazily (``select2plan.envs.TPVScene`` loads ``tpv_synth`` on first use), so
that adapters with heavy optional dependencies can live next to them without slowing imports.
"""

from __future__ import annotations

from select2plan._lazy import lazy_attributes

_LAZY = {
    # synthetic world
    "ROBOT_MARKER_DICT": "tpv_synth",
    "ROBOT_MARKER_ID": "tpv_synth",
    "Cuboid": "tpv_synth",
    "Materials": "tpv_synth",
    "apply_homography": "tpv_synth",
    "sample_frame": "tpv_synth",
    "GoalState": "tpv_synth",
    "GroundTruth": "tpv_synth",
    "Obstacle": "tpv_synth",
    "PinholeCamera": "tpv_synth",
    "RobotPose": "tpv_synth",
    "RobotState": "tpv_synth",
    "TPVFrame": "tpv_synth",
    "TPVScene": "tpv_synth",
    "generate_frames": "tpv_synth",
    "generate_scene": "tpv_synth",
    "generate_scenes": "tpv_synth",
    "plan_keypoint_path": "tpv_synth",
    # first person
    "AgentState": "fpv_base",
    "EpisodeSpec": "fpv_base",
    "FPVEnvironment": "fpv_base",
    "ObjectInfo": "fpv_base",
    "Observation": "fpv_base",
    "OfflineFPVEnv": "fpv_offline",
    "AI2ThorEnv": "ai2thor_env",
    # closed loop
    "ClosedLoopRun": "tpv_closed_loop",
    "PlanStep": "tpv_closed_loop",
    "draw_closed_loop": "tpv_closed_loop",
    "oracle_planner": "tpv_closed_loop",
    "run_closed_loop": "tpv_closed_loop",
    # dataset format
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
