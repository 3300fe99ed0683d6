"""Moved to :mod:`select2plan.envs.fpv.ai2thor`; this path re-exports it for old imports."""

from select2plan.envs.fpv.ai2thor import (
    ITHOR_SCENE_RANGES,
    KNOWN_SCENES_PER_TYPE,
    SUPPORTED_ACTIONS,
    AI2ThorEnv,
    FPVEnvError,
    SceneInfo,
    ithor_scenes,
    observation_from_event,
    scene_type_of,
)

__all__ = ["ITHOR_SCENE_RANGES", "KNOWN_SCENES_PER_TYPE", "SUPPORTED_ACTIONS", "AI2ThorEnv",
           "FPVEnvError", "SceneInfo", "ithor_scenes", "observation_from_event", "scene_type_of"]
