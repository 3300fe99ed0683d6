"""What the Python benches share (they import the package, never tests/)."""

from __future__ import annotations

import argparse


def frame_size(text: str) -> tuple[int, int]:
    """An argparse type: ``"640x480"`` -> (640, 480)."""
    w, sep, h = text.partition("x")
    try:
        size = (int(w), int(h))
    except ValueError:
        size = (0, 0)
    if not sep or min(size) < 1:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT in pixels, got {text!r}")
    return size
