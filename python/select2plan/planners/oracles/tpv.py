"""The synthetic world's ground truth as a TPV planner: an oracle, not a VLM and not
Select2Plan, used to drive the closed loop and as the upper reference of the evaluations."""

from __future__ import annotations

import math
import time

import numpy as np

from select2plan.envs.tpv.groundtruth import NEIGHBOUR_RINGS, plan_keypoint_path
from select2plan.envs.tpv.scene import TPVScene
from select2plan.errors import InputError
from select2plan.keypoints import KeypointParams, Keypoints
from select2plan.planners.base import Plan, TPVInput


class OracleTPVPlanner:
    """The first ``horizon`` labels of the safe keypoint chain that minimises floor length +
    geodesic cost-to-go to the goal in ``scene``
    (:func:`~select2plan.envs.tpv.groundtruth.plan_keypoint_path`, what the paper's annotators
    would pick), or no labels once no keypoint is nearer the goal (by cost-to-go) than the
    robot.

    Where no chain makes progress at the ground truth's clearance (robot radius + margin), it
    tries again at radius + half the margin: a passage that keeps the robot clear, but not
    the whole margin along straight keypoint edges, is still a way to the goal. Where none
    does at either, edges up to ``far_rings`` ring spacings are tried (same clearances; a
    ring-by-ring dead end that a longer straight edge leaves; None: not tried).

    It knows the scene's true geometry (privileged): robot and goal pixels are mapped to the
    floor through the scene's homography. ``params`` lays the keypoints when the caller gives
    none (default: the synthetic world's layout for the scene's frame size) and sets the
    neighbour radius (``NEIGHBOUR_RINGS`` ring spacings).
    """

    name = "oracle"

    def __init__(self, scene: TPVScene, *, horizon: int = 4,
                 params: KeypointParams | None = None,
                 far_rings: float | None = 4.0) -> None:
        if horizon < 1:
            raise ValueError(f"horizon: must be at least 1, got {horizon}")
        if far_rings is not None and not (math.isfinite(far_rings)
                                          and far_rings > NEIGHBOUR_RINGS):
            raise InputError(f"far_rings: expected None or a number of ring spacings above "
                             f"{NEIGHBOUR_RINGS}, got {far_rings}")
        self.far_rings = far_rings
        self.scene = scene
        self.horizon = horizon
        self.params = params or KeypointParams.default(scene.width, scene.height)

    def plan(self, inp: TPVInput, keypoints: Keypoints | None = None) -> Plan:
        """Plan one frame of ``scene`` from its ground truth."""
        t0 = time.perf_counter()
        p, sc = self.params, self.scene
        kp = keypoints if keypoints is not None else p.compute(
            inp.floor_mask, inp.robot_xy, homography=sc.image_to_floor)
        robot = sc.to_floor(np.asarray([inp.robot_xy], dtype=np.float64))[0]
        goal = sc.to_floor(np.asarray([inp.goal[:2]], dtype=np.float64))[0]
        rings = [r for r in (NEIGHBOUR_RINGS, self.far_rings) if r is not None]
        for ring, clear in [(r, c) for r in rings
                            for c in (sc.clearance_radius, sc.robot_radius + sc.margin / 2)]:
            gt = plan_keypoint_path(sc, kp, robot, goal,
                                    neighbour_radius=ring * p.ring_spacing,
                                    on_floor=p.on_floor, clearance=clear)
            if gt.labels:
                break
        labels: list[int] = []
        error = None
        if not gt.reachable:
            error = "oracle: no keypoint is reachable from the robot"
        elif not gt.labels:
            error = ("oracle: no reachable keypoint is nearer the goal (by cost-to-go) than "
                     "the robot")
        else:
            labels = [int(v) for v in gt.labels[: self.horizon]]
        return Plan(labels=labels, pixel_path=kp.path(labels), dangerous=list(gt.dangerous),
                    explanation="Oracle (no VLM): the synthetic world's ground truth, the "
                    "safe keypoint chain of least length + cost-to-go to the goal.",
                    planner=self.name,
                    keypoints=kp, latency_s=time.perf_counter() - t0, error=error)


__all__ = ["OracleTPVPlanner"]
