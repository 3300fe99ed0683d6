"""Moved to :mod:`select2plan.datasets.tpv` (schema, reader, writer); this old path re-exports
its names. A synthetic frame converts itself to a record (``TPVFrame.as_dataset_frame``)."""

from select2plan.datasets.tpv import (
    FORMAT_NAME,
    FORMAT_VERSION,
    SOURCES,
    DatasetFrame,
    KeypointParams,
    SupportsDatasetFrame,
    TPVDataset,
    TPVDatasetError,
    TPVDatasetWriter,
    TPVGoal,
    TPVRecord,
    TPVRobot,
    check_record,
    image_size,
    load_tpv_dataset,
    parse_record,
    read_mask,
    write_tpv_dataset,
)

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "SOURCES", "DatasetFrame", "KeypointParams",
           "SupportsDatasetFrame", "TPVDataset", "TPVDatasetError", "TPVDatasetWriter", "TPVGoal",
           "TPVRecord", "TPVRobot", "check_record", "image_size", "load_tpv_dataset",
           "parse_record", "read_mask", "write_tpv_dataset"]
