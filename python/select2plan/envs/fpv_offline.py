"""Moved to :mod:`select2plan.envs.fpv.offline` (rooms in :mod:`select2plan.envs.fpv.scenes`,
frames in :mod:`select2plan.envs.fpv.render`); this path re-exports it for old imports."""

from select2plan.envs.fpv.offline import (
    AGENT_Y,
    CAMERA_HEIGHT,
    DIRECTIONS,
    FREE,
    HORIZON_MAX,
    HORIZON_MIN,
    KNOWN_SCENES,
    NOVEL_SCENES,
    OBJECT_SPECS,
    SCENE_OBJECTS,
    WALL,
    WALL_HEIGHT,
    Action,
    ObjectSpec,
    OfflineFPVEnv,
    OfflineObject,
    OfflineScene,
    generate_scene,
    scene_from_ascii,
    scene_names,
    yaw_direction,
)

__all__ = ["AGENT_Y", "CAMERA_HEIGHT", "DIRECTIONS", "FREE", "HORIZON_MAX", "HORIZON_MIN",
           "KNOWN_SCENES", "NOVEL_SCENES", "OBJECT_SPECS", "SCENE_OBJECTS", "WALL", "WALL_HEIGHT",
           "Action", "ObjectSpec", "OfflineFPVEnv", "OfflineObject", "OfflineScene",
           "generate_scene", "scene_from_ascii", "scene_names", "yaw_direction"]
