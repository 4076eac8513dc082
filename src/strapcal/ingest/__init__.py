"""Raw recordings in, checked SAMPLES frames out.

Readers (:mod:`strapcal.ingest.readers`, :mod:`strapcal.ingest.ulog`) parse CSV/Parquet with a
column mapping, imucal-style and imu_tk-style files and PX4 ULog logs; each has a bytes-level
``parse_*`` function and a path-level ``read_*`` wrapper. :mod:`strapcal.ingest.checks` holds the
vectorised input checks; :mod:`strapcal.ingest.session` turns a session folder's bytes into samples
and a SESSIONS row (what the ``ingest.datasets`` stage runs).
"""

from __future__ import annotations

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
    "load_session",
    "model_options",
    "parse_imu_tk",
    "parse_imucal",
    "parse_mapping",
    "parse_table",
    "parse_ulog",
    "read_csv",
    "read_imu_tk",
    "read_imucal",
    "read_parquet",
    "read_ulog",
    "resolve_protocol_yaml",
    "resolve_session_sensor_model",
    "samples_from_frame",
]
