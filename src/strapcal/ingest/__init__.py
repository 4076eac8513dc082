"""Raw recordings in, checked SAMPLES frames out.

Readers (:mod:`strapcal.ingest.readers`, :mod:`strapcal.ingest.ulog`,
:mod:`strapcal.ingest.dataflash`, :mod:`strapcal.ingest.rosbag`) parse CSV/Parquet with a column
mapping, imucal-style and imu_tk-style files, PX4 ULog logs, ArduPilot DataFlash logs and ROS bags;
each has a path-level ``read_*`` function, and those whose library reads from memory a bytes-level
``parse_*`` one. Log readers return a :class:`~strapcal.ingest.logs.LogResult` (the topic read,
the sensor's ``device_id``, the start time). :mod:`strapcal.ingest.recording` picks the reader of
a file (what ``strapcal import`` and ``strapcal calibrate`` both call). :mod:`strapcal.ingest.checks` holds the
vectorised input checks; :mod:`strapcal.ingest.session` turns a session folder's bytes into samples
and a SESSIONS row (what the ``ingest.datasets`` stage runs).
"""

from __future__ import annotations

from strapcal.ingest.dataflash import read_dataflash
from strapcal.ingest.logs import LogResult
from strapcal.ingest.readers import (
    FERRARIS_SECTIONS,
    SAMPLE_COLUMNS,
    SECTIONS_SCHEMA,
    TIME_UNITS,
    IngestResult,
    model_options,
    parse_imu_tk,
    parse_imucal,
    parse_mapping,
    parse_table,
    read_csv,
    read_imu_tk,
    read_imucal,
    read_parquet,
    samples_from_frame,
)
from strapcal.ingest.rosbag import read_rosbag
from strapcal.ingest.session import (
    load_session,
    resolve_protocol_yaml,
    resolve_session_sensor_model,
)
from strapcal.ingest.ulog import parse_ulog, read_ulog

__all__ = [
    "FERRARIS_SECTIONS",
    "SAMPLE_COLUMNS",
    "SECTIONS_SCHEMA",
    "TIME_UNITS",
    "IngestResult",
    "LogResult",
    "load_session",
    "model_options",
    "parse_imu_tk",
    "parse_imucal",
    "parse_mapping",
    "parse_table",
    "parse_ulog",
    "read_csv",
    "read_dataflash",
    "read_imu_tk",
    "read_imucal",
    "read_parquet",
    "read_rosbag",
    "read_ulog",
    "resolve_protocol_yaml",
    "resolve_session_sensor_model",
    "samples_from_frame",
]
