"""Moved to :mod:`select2plan.envs.fpv.base`; this path re-exports it for old imports."""

from select2plan.envs.fpv.base import (
    SCENE_TYPES,
    TEST_OBJECTS,
    TRAIN_OBJECTS,
    AgentState,
    EpisodeSpec,
    FPVEnvError,
    FPVEnvironment,
    ObjectInfo,
    Observation,
)

__all__ = ["SCENE_TYPES", "TEST_OBJECTS", "TRAIN_OBJECTS", "AgentState", "EpisodeSpec",
           "FPVEnvError", "FPVEnvironment", "ObjectInfo", "Observation"]
