"""Ground truth of a synthetic frame, as the paper's annotators would give it.

The label sequence a careful human would pick (the shortest collision-free chain of
neighbouring keypoints from the robot to the reachable keypoint nearest the goal, by floor
length) and the dangerous labels (keypoints closer than robot radius + margin to an obstacle
footprint or a wall). It needs only the floor geometry (:class:`FloorGeometry`), which
:class:`~select2plan.envs.tpv.scene.TPVScene` provides.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from select2plan.envs.tpv.geometry import FloatArray
from select2plan.keypoints import Keypoints, shortest_paths


class FloorGeometry(Protocol):
    """What ground truth needs of a scene: its clearances (metres) and the image -> floor map."""

    @property
    def clearance_radius(self) -> float: ...

    def clearance(self, floor_xy: npt.ArrayLike) -> FloatArray: ...

    def segment_clearance(self, a: npt.ArrayLike, b: npt.ArrayLike) -> FloatArray: ...

    def to_floor(self, image_xy: npt.ArrayLike) -> FloatArray: ...


@dataclass(frozen=True)
class GroundTruth:
    """Ground-truth annotation of one frame (labels of its keypoints).

    ``labels``: the full chain from the robot (label 0, not included) to ``final_label``, the
    reachable keypoint nearest the goal; planners that predict a few points ahead (the paper's
    3-4) compare with a prefix. ``dangerous``: keypoints whose floor point is closer than
    ``clearance`` metres (robot radius + margin) to an obstacle footprint or a wall.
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
    footprints; weights are floor lengths. Dijkstra from the robot; the final label is the
    reachable keypoint nearest the goal (ties to the lower label); the sequence is its shortest
    chain. Chains of neighbours, not straight shots, because annotators pick points ring by ring.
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
    if on_floor:
        nodes_layout = nodes_floor
    else:
        c = np.asarray(keypoints.center, dtype=np.float64)
        nodes_layout = np.vstack([c[None], keypoints.xy.astype(np.float64)[safe]])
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
    dist, prev = shortest_paths(adj)
    reach = np.flatnonzero(np.isfinite(dist[1:])) + 1
    reachable = tuple(sorted(int(labels[safe[r - 1]]) for r in reach))
    if len(reach) == 0:
        return GroundTruth(labels=(), dangerous=dangerous, final_label=None, reachable=(),
                           path_length=0.0, goal_distance=float(np.linalg.norm(goal - robot)),
                           clearance=clear, blocked=blocked)
    gd = np.linalg.norm(nodes_floor[reach] - goal, axis=1)
    order = np.lexsort((labels[safe[reach - 1]], np.round(gd, 9)))
    best = int(reach[order[0]])
    chain = []
    v = best
    while v > 0:
        chain.append(int(labels[safe[v - 1]]))
        v = int(prev[v])
    chain.reverse()
    return GroundTruth(labels=tuple(chain), dangerous=dangerous, final_label=chain[-1],
                       reachable=reachable, path_length=float(dist[best]),
                       goal_distance=float(gd[order[0]]), clearance=clear, blocked=blocked)


__all__ = ["FloorGeometry", "GroundTruth", "plan_keypoint_path"]
