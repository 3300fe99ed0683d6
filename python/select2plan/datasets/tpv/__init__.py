"""The TPV dataset format: annotated CCTV frames with keypoints and ground-truth label paths.

A dataset is a folder::

    dataset.json        {"format": "select2plan-tpv", "version": 1, "records": "records.jsonl"}
    records.jsonl       one record (JSON object) per line (or "records": [ ... ] inline)
    frames/<id>.png     the camera frames (PNG or JPEG, BGR when read with OpenCV)
    masks/<name>.png    floor masks (non-zero = traversable floor), usually one per camera

docs/tpv-dataset.md describes every field. :func:`load_tpv_dataset` validates a dataset
completely (files, image sizes, labels, sources, version) and raises :class:`TPVDatasetError`,
an :class:`~select2plan.errors.InputError` (so a ``ValueError``) naming the record id and the
field; images are read lazily. :class:`TPVDatasetWriter` writes one, validating each record as
it is added. The format knows no environment: a frame source hands it :class:`DatasetFrame`s.
"""

from select2plan.datasets.tpv.images import image_size, read_mask
from select2plan.datasets.tpv.reader import TPVDataset, load_tpv_dataset
from select2plan.datasets.tpv.schema import (
    FORMAT_NAME,
    FORMAT_VERSION,
    SOURCES,
    DatasetFrame,
    KeypointParams,
    SupportsDatasetFrame,
    TPVDatasetError,
    TPVGoal,
    TPVRecord,
    TPVRobot,
    check_record,
    parse_record,
)
from select2plan.datasets.tpv.writer import TPVDatasetWriter, write_tpv_dataset

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "SOURCES",
    "DatasetFrame",
    "KeypointParams",
    "SupportsDatasetFrame",
    "TPVDataset",
    "TPVDatasetError",
    "TPVDatasetWriter",
    "TPVGoal",
    "TPVRecord",
    "TPVRobot",
    "check_record",
    "image_size",
    "load_tpv_dataset",
    "parse_record",
    "read_mask",
    "write_tpv_dataset",
]
