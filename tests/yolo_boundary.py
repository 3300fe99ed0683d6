"""``select2plan`` with ONE thing replaced, for the DDS closed loop of ``ros tpv --robot-source
yolo`` (tests/ros_driver.py, scenario ``yolo``): ultralytics' ``Model.predict``.

Why: an untrained YOLO (what a test can build without downloading weights) finds no robot, and
training one on the synthetic robot is far too slow for a test. Everything else is the real
code path: the CLI, the node, the real ``ultralytics.YOLO`` loaded from a ``.pt`` file the test
saved, :class:`select2plan.perception.yolo.YoloLocator` reading real ``ultralytics`` ``Results``
/ ``Boxes`` objects, the controller's heading bootstrap and tracker.

The replacement ``predict`` is a detector that looks at the image it is given and nothing
else (no pose is passed from the simulator): background subtraction against the same scene
rendered without the robot (``S2P_YOLO_SCENE=seed,frame,width,height`` names the scene the
simulator renders), the bounding box of the largest changed blob (the robot's body, its parts
joined by a 7 x 7 dilation; the soft shadow is below the threshold), confidence 0.9, class 0.
Like a trained YOLO it gives a box and no heading.

Usage: python yolo_boundary.py ARGS...  (the ``select2plan`` command line)
"""

from __future__ import annotations

import os
import sys
from typing import Any

import numpy as np


def _background() -> Any:
    """The scene the simulator renders, without the robot (it is placed far outside)."""
    from select2plan.envs import generate_frames, generate_scene

    seed, frame_i, width, height = (int(v) for v in os.environ["S2P_YOLO_SCENE"].split(","))
    redraws: list[dict[str, Any]] = []
    frame = list(generate_frames(frame_i + 1, seed, rooms=1, cameras=1, redraws=redraws))[-1]
    variant = max((int(r["variant"]) for r in redraws if "variant" in r), default=0)
    scene = generate_scene(seed, 0, 0, variant=variant, width=width, height=height)
    assert frame.goal is not None
    goal = (frame.goal.floor_x, frame.goal.floor_y)
    return scene.render((100.0, 100.0, 0.0), goal_floor=goal, noise_seed=12345).image


def install() -> None:
    """Replace ``ultralytics.engine.model.Model.predict`` by the background-subtraction box
    detector (see the module docstring)."""
    import cv2
    import torch
    from ultralytics.engine.model import Model
    from ultralytics.engine.results import Results

    bg = _background().astype(np.int16)

    def predict(self: Any, source: Any = None, stream: bool = False, **kwargs: Any) -> list[Any]:
        img = np.asarray(source)
        diff = (np.abs(img.astype(np.int16) - bg).max(axis=2) > 90).astype(np.uint8)
        # a far robot is a few pixels: its changed parts come apart; joined by a dilation, the
        # box is that of the changed pixels of the largest joined blob
        n, lab, stats, _ = cv2.connectedComponentsWithStats(
            cv2.dilate(diff, np.ones((7, 7), np.uint8)))
        rows: list[list[float]] = []
        if n > 1:
            i = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
            ys, xs = np.nonzero((lab == i) & (diff != 0))
            if len(xs) >= 50:
                rows.append([float(xs.min()), float(ys.min()), float(xs.max() + 1),
                             float(ys.max() + 1), 0.9, 0.0])
        boxes = torch.tensor(rows, dtype=torch.float32).reshape(-1, 6)
        return [Results(orig_img=img, path="image0.png", names=self.names, boxes=boxes)]

    Model.predict = predict  # type: ignore[method-assign]


if __name__ == "__main__":
    os.environ.setdefault("YOLO_OFFLINE", "true")
    os.environ.setdefault("YOLO_AUTOINSTALL", "false")
    install()
    from select2plan.cli import main

    sys.exit(main(sys.argv[1:]))
