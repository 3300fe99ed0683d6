"""Dataset formats: :mod:`select2plan.datasets.tpv`, the TPV (CCTV) dataset format.

A lower layer: it imports only the keypoints, the errors and the optional-dependency table,
never an environment, a planner, the annotator or the CLI.
"""

from select2plan.datasets.tpv import (
    FORMAT_NAME,
    FORMAT_VERSION,
    DatasetFrame,
    KeypointParams,
    SupportsDatasetFrame,
    TPVDataset,
    TPVDatasetError,
    TPVDatasetWriter,
    TPVGoal,
    TPVRecord,
    TPVRobot,
    load_tpv_dataset,
    write_tpv_dataset,
)

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "DatasetFrame",
    "KeypointParams",
    "SupportsDatasetFrame",
    "TPVDataset",
    "TPVDatasetError",
    "TPVDatasetWriter",
    "TPVGoal",
    "TPVRecord",
    "TPVRobot",
    "load_tpv_dataset",
    "write_tpv_dataset",
]
