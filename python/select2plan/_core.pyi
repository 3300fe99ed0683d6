"""Type stubs of the native core (rust/py/)."""

from typing import Literal, final

import numpy as np
import numpy.typing as npt

__all__ = [
    "DifferentialDrive",
    "MemoryIndex",
    "PathTracker",
    "Unicycle",
    "__version__",
    "concentric_keypoints",
    "floor_clearance",
    "geodesic_distance",
    "mmr",
]

__version__: str

_Metric = Literal["cosine", "dot"]
_Picks = tuple[npt.NDArray[np.int64], npt.NDArray[np.float32]]

def mmr(
    embeddings: npt.ArrayLike,
    query: npt.ArrayLike,
    k: int,
    lambda_: float = 0.5,
    *,
    candidates: npt.ArrayLike | None = None,
    metric: _Metric = "cosine",
) -> _Picks:
    """Exact greedy Maximal Marginal Relevance over ``embeddings`` ([N, d]).

    Picks ``min(k, number of candidates)`` rows in selection order; the score of row i given the
    picked set C is ``lambda_ * rel(i) - (1 - lambda_) * max_{j in C} sim(i, j)`` (0 for empty C),
    ties to the lowest index, scores reported at selection time. float32 C-contiguous input is
    read in place (no copy); float64 is converted to float32. ``candidates`` restricts the search
    to some rows: integer row indices or a boolean mask of length N. Releases the GIL.
    """

@final
class MemoryIndex:
    """A prepared copy of a memory (normalised under cosine, stored as float32 or float16, plus
    an int8 sketch) for repeated exact MMR and top-k queries."""

    def __new__(
        cls,
        embeddings: npt.ArrayLike,
        *,
        metric: _Metric = "cosine",
        dtype: Literal["float32", "float16"] = "float32",
    ) -> MemoryIndex: ...
    def mmr(
        self,
        query: npt.ArrayLike,
        k: int,
        lambda_: float = 0.5,
        *,
        candidates: npt.ArrayLike | None = None,
    ) -> _Picks:
        """Exact greedy MMR, as :func:`select2plan.mmr`, over the stored rows."""
    def search(
        self, query: npt.ArrayLike, k: int, *, candidates: npt.ArrayLike | None = None
    ) -> _Picks:
        """Plain top-k by relevance (MMR with ``lambda_ = 1``), ties to the lowest index."""
    def mmr_batch(
        self, queries: npt.ArrayLike, k: int, lambda_: float = 0.5
    ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float32]]:
        """One MMR per row of ``queries`` ([B, d]); returns arrays of shape [B, min(k, N)]."""
    def __len__(self) -> int: ...
    @property
    def dim(self) -> int: ...
    @property
    def metric(self) -> str: ...
    @property
    def dtype(self) -> str: ...
    @property
    def nbytes(self) -> int: ...

_F32 = npt.NDArray[np.float32]
_KeypointArrays = tuple[
    npt.NDArray[np.int32], _F32, npt.NDArray[np.int32], _F32, _F32 | None
]

def concentric_keypoints(
    floor_mask: npt.ArrayLike,
    center: npt.ArrayLike,
    *,
    ring_spacing: float,
    point_spacing: float | None = None,
    max_radius: float | None = None,
    clearance: float = 0.0,
    start_angle: float = 0.0,
    floor_homography: npt.ArrayLike | None = None,
) -> _KeypointArrays:
    """Raw arrays (labels, xy, ring, angle, floor_xy | None); the public wrapper is
    :func:`select2plan.concentric_keypoints`."""

def floor_clearance(floor_mask: npt.ArrayLike) -> _F32:
    """Exact Euclidean distance (pixels) from each pixel to the nearest non-floor pixel: 0 on
    non-floor pixels, inf everywhere when the mask is all floor."""

def geodesic_distance(
    floor_mask: npt.ArrayLike,
    goal_xy: npt.ArrayLike,
    *,
    clearance: float = 0.0,
    floor_homography: npt.ArrayLike | None = None,
) -> _F32:
    """Cost-to-go: the shortest-path length from every pixel to the goal through passable floor,
    float32 [H, W]; inf where the goal cannot be reached (non-floor, too little clearance, or
    cut off). The goal's pixel is 0.

    ``floor_mask`` [H, W]: non-zero = floor (bool or numbers). ``goal_xy``: (x, y) pixels,
    x = column; its pixel (x, y rounded) must be passable floor. A pixel is *passable* when it is
    floor and at least ``clearance`` from the nearest non-floor pixel that borders the floor
    (8-adjacent to a floor pixel), measured between pixel centres: in pixels this is exactly the
    Euclidean distance transform (:func:`floor_clearance`). Paths move between passable pixel
    centres by 32 moves (8 neighbours, knight moves, (3, 2) and (4, 3)), a move only when every
    pixel its straight segment meets is passable (no corner cutting); reachable pixels are
    exactly the goal's 4-connected component of passable pixels.

    With ``floor_homography`` (3x3, image pixel -> floor plane, as for
    :func:`concentric_keypoints`), a move costs the floor distance between the floor points of
    its two pixel centres, so the result is in floor units (e.g. metres), and ``clearance`` is
    the floor distance from a pixel's floor point to the border pixels' floor points (exact,
    not a scale approximation). The goal's side of the horizon is "in front of the camera";
    every floor pixel must map there.

    Accuracy, against the any-angle distance (the shortest polyline through passable pixel
    centres whose segments meet only passable pixels): never below it; in pixels at most 6.1 %
    above (2.75 % on open floor, 4.77 % in single-pixel corridors). In floor units the moves are
    refined for the homography's anisotropy (up to 8 pixels long): 2.75 % on open floor for
    anisotropy (Jacobian singular-value ratio) up to about 4, within 6.1 % where the passable
    floor is at least 2 pixels thick (tested up to anisotropy 3). Thin pixels (in no 2 x 2 block
    of passable ones: single-pixel corridors and necks) also move straight to every thin pixel
    within 40 pixels in sight, so thin floor is within 8 % for anisotropy up to 3 (measured:
    single-pixel corridors in every direction up to 40 pixels 1.0 / 1.8 / 3.9 % at anisotropy
    1.5 / 2 / 3; random thin masks under cameras 5.3 %). Steeper and rolled cameras too (rays
    down to 4 degrees over the floor, roll up to 35 degrees, anisotropy up to about 7): at most
    5.3 % on 3000 random masks (tested at 8 %). Not covered: an affine stretch along an oblique
    image direction (which no camera in that sample produced) can make a short path squeezed
    between two obstacle corners up to ~13 % long, on thick or thin floor.

    Releases the GIL. Keeps its large working buffers (about 20-30 bytes per pixel in floor
    units, at most 256 MiB in all) for the next call, which then needs no fresh memory from the
    system; results do not depend on it. Bad input raises
    :class:`select2plan.errors.InputError` (a ValueError) naming the argument: an empty, all-zero
    or non-2-D mask; a goal off the image, not on the floor or not passable; a negative or
    non-finite clearance; a homography that is not 3x3, not finite, singular, puts the goal on
    the horizon or maps a floor pixel behind the camera.
    """

@final
class PathTracker:
    """Tracks the polyline from the robot's pose at the first step through ``waypoints`` with
    PD on the signed cross-track error plus a proportional heading term (Robinson et al.,
    IROS 2023). Defaults are for floor metres and seconds; every keyword left as None takes
    its tuned default (see ``.gains``). In pixels, multiply ``v_max``, ``goal_tolerance`` and
    ``slow_radius`` by the pixels per metre and divide ``kp`` and ``kd`` by it. ``done`` turns
    true within ``goal_tolerance`` of the last waypoint, on the last segment only."""

    def __new__(
        cls,
        waypoints: npt.ArrayLike,
        *,
        kp: float | None = None,
        kd: float | None = None,
        k_heading: float | None = None,
        v_max: float | None = None,
        omega_max: float | None = None,
        goal_tolerance: float | None = None,
        slow_radius: float | None = None,
        min_speed: float | None = None,
        align_angle: float | None = None,
    ) -> PathTracker: ...
    def step(self, x: float, y: float, theta: float, dt: float) -> tuple[float, float]:
        """One control step from pose (x, y, theta) over ``dt``: returns (v, omega)."""
    def reset(self, waypoints: npt.ArrayLike) -> None:
        """Replaces the path (a re-plan); the next step starts it from the robot's pose."""
    def simulate(
        self,
        start: tuple[float, float, float],
        *,
        dt: float,
        max_steps: int = 10000,
        wheel_base: float | None = None,
        max_wheel_speed: float | None = None,
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], bool]:
        """Closed loop in Rust: (poses [T, 3], cross-track errors [T - 1], done)."""
    @property
    def waypoints(self) -> npt.NDArray[np.float64]: ...
    @property
    def cross_track_error(self) -> float: ...
    @property
    def heading_error(self) -> float: ...
    @property
    def waypoints_reached(self) -> int: ...
    @property
    def done(self) -> bool: ...
    @property
    def segment(self) -> int: ...
    @property
    def gains(self) -> dict[str, float]: ...

@final
class Unicycle:
    """A unicycle (x, y, theta) integrated exactly for constant (v, omega)."""

    def __new__(cls, x: float = 0.0, y: float = 0.0, theta: float = 0.0) -> Unicycle: ...
    def step(self, v: float, omega: float, dt: float) -> None: ...
    @property
    def x(self) -> float: ...
    @property
    def y(self) -> float: ...
    @property
    def theta(self) -> float: ...
    @property
    def pose(self) -> tuple[float, float, float]: ...

@final
class DifferentialDrive:
    """A unicycle with wheel speed limits; over-limit commands are scaled, curvature kept."""

    def __new__(
        cls,
        x: float = 0.0,
        y: float = 0.0,
        theta: float = 0.0,
        *,
        wheel_base: float,
        max_wheel_speed: float,
    ) -> DifferentialDrive: ...
    def step(self, v: float, omega: float, dt: float) -> None: ...
    def limit(self, v: float, omega: float) -> tuple[float, float]: ...
    @property
    def x(self) -> float: ...
    @property
    def y(self) -> float: ...
    @property
    def theta(self) -> float: ...
    @property
    def pose(self) -> tuple[float, float, float]: ...
    @property
    def wheel_base(self) -> float: ...
    @property
    def max_wheel_speed(self) -> float: ...
