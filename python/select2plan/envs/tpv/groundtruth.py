"""Ground truth of a synthetic frame, as the paper's annotators would give it.

The label sequence a careful human would pick (the collision-free chain of neighbouring
keypoints from the robot that minimises floor length + geodesic cost-to-go to the goal from its
end, so it goes around furniture rather than stopping in front of it) and the dangerous labels
(keypoints closer than robot radius + margin to an obstacle footprint or a wall). It needs
only the floor geometry (:class:`FloorGeometry`), which
:class:`~select2plan.envs.tpv.scene.TPVScene` provides.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from select2plan.envs.tpv.geometry import FloatArray
from select2plan.keypoints import Keypoints, best_chain, sample_field

#: Keypoints closer than this many ring spacings are neighbours in the ground-truth graph (the
#: oracle's and the generator's): wide enough to thread a gap between two dangerous keypoints.
NEIGHBOUR_RINGS = 2.5


class FloorGeometry(Protocol):
    """What ground truth needs of a scene: its clearances (metres), the image -> floor map and
    the geodesic cost-to-go to a floor goal (per pixel, metres; None where it has none)."""

    @property
    def clearance_radius(self) -> float: ...

    def clearance(self, floor_xy: npt.ArrayLike) -> FloatArray: ...

    def segment_clearance(self, a: npt.ArrayLike, b: npt.ArrayLike) -> FloatArray: ...

    def to_floor(self, image_xy: npt.ArrayLike) -> FloatArray: ...

    def cost_to_go(self, goal_floor: Sequence[float],
                   clearance: float) -> npt.NDArray[np.float32] | None: ...


@dataclass(frozen=True)
class GroundTruth:
    """Ground-truth annotation of one frame (labels of its keypoints).

    ``labels``: the full chain from the robot (label 0, not included) to ``final_label``, the
    end of the chain that minimises floor length + geodesic cost-to-go to the goal; planners
    that predict a few points ahead (the paper's 3-4) compare with a prefix.
    ``dangerous``: keypoints whose floor point is closer than ``clearance`` metres (robot
    radius + margin) to an obstacle footprint or a wall.
    ``reachable``: keypoints connected to the robot in the collision-free keypoint graph.
    """

    labels: tuple[int, ...]
    dangerous: tuple[int, ...]
    final_label: int | None
    reachable: tuple[int, ...]
    path_length: float  # floor metres along robot -> labels
    goal_distance: float  # floor metres from final_label (or the robot) to the goal
    clearance: float
    blocked: bool  # the straight robot->goal segment hits an inflated obstacle

    def to_json(self) -> dict[str, Any]:
        """The ground truth as JSON (the dataset record's floor truth)."""
        return {"labels": list(self.labels), "dangerous": list(self.dangerous),
                "final_label": self.final_label, "path_length": round(self.path_length, 4),
                "goal_distance": round(self.goal_distance, 4),
                "clearance": self.clearance, "blocked": self.blocked}


def plan_keypoint_path(scene: FloorGeometry, keypoints: Keypoints, robot_floor: Sequence[float],
                       goal_floor: Sequence[float], *, neighbour_radius: float,
                       on_floor: bool = False, clearance: float | None = None) -> GroundTruth:
    """The label sequence a careful human would pick, and the dangerous labels.

    Graph: the robot (label 0) and every keypoint that is not dangerous; an edge joins two
    nodes closer than ``neighbour_radius`` (pixels, or floor metres when ``on_floor``) whose
    floor segment keeps ``clearance`` (default robot radius + margin) from walls and obstacle
    footprints; weights are floor lengths. The chain is the one shared search
    (:func:`~select2plan.keypoints.best_chain`): least floor length + geodesic cost-to-go to the
    goal (``scene.cost_to_go`` with the same clearance) from its end; where the goal cannot be
    reached at all, straight-line distance stands in for the cost-to-go. Chains of neighbours,
    not straight shots, because annotators pick points ring by ring.
    """
    clear = scene.clearance_radius if clearance is None else float(clearance)
    labels = keypoints.labels.astype(np.int64)
    if keypoints.floor_xy is not None:
        kf = keypoints.floor_xy.astype(np.float64)
    else:
        kf = scene.to_floor(keypoints.xy.astype(np.float64)) if len(labels) else np.zeros((0, 2))
    robot = np.asarray(robot_floor, dtype=np.float64)[:2]
    goal = np.asarray(goal_floor, dtype=np.float64)[:2]
    blocked = bool(scene.segment_clearance(robot, goal)[0] < clear)
    danger = scene.clearance(kf) < clear if len(labels) else np.zeros(0, dtype=bool)
    dangerous = tuple(int(v) for v in labels[danger])
    safe = np.flatnonzero(~danger)
    nodes_floor = np.vstack([robot[None], kf[safe]])
    c = np.asarray(keypoints.center, dtype=np.float64)
    nodes_image = np.vstack([c[None], keypoints.xy.astype(np.float64)[safe]])
    nodes_layout = nodes_floor if on_floor else nodes_image
    n = len(nodes_floor)
    diff = nodes_layout[:, None, :] - nodes_layout[None, :, :]
    near = np.hypot(diff[..., 0], diff[..., 1]) <= neighbour_radius
    ii, jj = np.nonzero(np.triu(near, k=1))
    adj: list[list[tuple[int, float]]] = [[] for _ in range(n)]
    if len(ii):
        # a robot already inside the inflation (closed loop) may leave it: its edges need only
        # keep the clearance it has
        need = np.where(ii == 0, min(clear, float(scene.clearance(robot)[0]) - 1e-9), clear)
        ok = scene.segment_clearance(nodes_floor[ii], nodes_floor[jj]) >= need
        lengths = np.hypot(*(nodes_floor[ii] - nodes_floor[jj]).T)
        for i, j, good, w in zip(ii.tolist(), jj.tolist(), ok.tolist(), lengths.tolist(),
                                 strict=True):
            if good:
                adj[i].append((j, w))
                adj[j].append((i, w))
    field = scene.cost_to_go((float(goal[0]), float(goal[1])), clear)
    cost = sample_field(field, nodes_image) if field is not None else np.full(n, np.inf)
    euclid = np.linalg.norm(nodes_floor - goal, axis=1)
    choice = best_chain(adj, cost)
    reach = np.flatnonzero(np.isfinite(choice.dist[1:])) + 1
    if not np.isfinite(cost[reach]).any():
        choice = best_chain(adj, euclid)  # the goal is cut off: get as near as the floor allows
    reachable = tuple(sorted(int(labels[safe[r - 1]]) for r in reach))
    if choice.end is None:
        return GroundTruth(labels=(), dangerous=dangerous, final_label=None,
                           reachable=reachable, path_length=0.0,
                           goal_distance=float(euclid[0]), clearance=clear, blocked=blocked)
    chain = [int(labels[safe[v - 1]]) for v in choice.nodes]
    return GroundTruth(labels=tuple(chain), dangerous=dangerous, final_label=chain[-1],
                       reachable=reachable, path_length=choice.length,
                       goal_distance=float(euclid[choice.end]), clearance=clear,
                       blocked=blocked)


__all__ = ["NEIGHBOUR_RINGS", "FloorGeometry", "GroundTruth", "plan_keypoint_path"]
