"""Annotators: draw the numbered candidate actions on a frame and keep the label -> pixel maps.

TPV (third-person, CCTV): :func:`annotate_tpv` writes "0" on the robot and the numbered floor
keypoints around it, optionally cropped to the labels and the goal. FPV (first-person):
:func:`annotate_fpv` writes the command numbers on a semicircle. The command vocabulary itself
(:class:`CommandSet`) lives in :mod:`select2plan.envs.fpv.commands`; it is re-exported here for
old imports.
"""

from select2plan.annotate.fpv import FPVAnnotation, annotate_fpv
from select2plan.annotate.tpv import (
    LabelStyle,
    TPVAnnotation,
    annotate_tpv,
    default_font_scale,
    draw_label,
)
from select2plan.envs.fpv.commands import CommandSet

__all__ = ["CommandSet", "FPVAnnotation", "LabelStyle", "TPVAnnotation", "annotate_fpv",
           "annotate_tpv", "default_font_scale", "draw_label"]
