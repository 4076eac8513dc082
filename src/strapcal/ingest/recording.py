"""One entry point to every reader: a recording file (or the imu_tk pair) to an IngestResult.

``strapcal import`` and ``strapcal calibrate`` both read through :func:`read_recording`, so the
one-shot command accepts exactly what a project can import: CSV and Parquet (columns found by
name, see :func:`guess_mapping`), imucal files with their sections, the imu_tk accelerometer +
gyro pair, PX4 ULog logs, ArduPilot DataFlash ``.bin`` logs and ROS 1/ROS 2 bags.
:func:`recording_date` says which date a recording has, and where it comes from.
"""

from __future__ import annotations

import datetime as _dt
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from strapcal.errors import ConfigError, InputError
from strapcal.ingest.readers import IngestResult

__all__ = ["FORMATS", "INDEX_COLUMNS", "LOG_FORMATS", "TIME_COLUMNS", "guess_format",
           "guess_mapping", "read_recording", "recording_date"]  # fmt: skip

#: The formats :func:`read_recording` reads.
FORMATS = ("csv", "parquet", "imucal", "imu_tk", "ulog", "dataflash", "rosbag")
#: The log formats: SI units of their own (m/s^2, rad/s), a topic to choose (``topic``).
LOG_FORMATS = ("ulog", "dataflash", "rosbag")
#: The formats with sensor instances to choose (``instance``).
INSTANCE_FORMATS = ("ulog", "dataflash")
#: Column names taken for time (seconds) when no mapping names it, in order of preference.
TIME_COLUMNS = ("t", "time", "time_s", "timestamp")
#: Column names taken for a sample index (timed with the sample rate).
INDEX_COLUMNS = ("n_samples", "sample", "samples", "index", "sample_index")


def guess_format(path: Path, *, gyro_file: Path | None = None) -> str:
    """The format of ``path`` from its suffix (``imu_tk`` when a gyro file is paired with it)."""
    from strapcal.ingest.rosbag import is_rosbag

    if gyro_file is not None:
        return "imu_tk"
    if is_rosbag(path):
        return "rosbag"
    suffix = path.suffix.lower()
    if suffix in (".parquet", ".pq"):
        return "parquet"
    if suffix in (".csv",):
        return "csv"
    if suffix == ".ulg":
        return "ulog"
    if suffix == ".bin":
        return "dataflash"
    raise ConfigError(
        f"{path}: cannot tell the format from the suffix {suffix!r}; give --format "
        f"({', '.join(FORMATS)})"
    )


def guess_mapping(columns: list[str]) -> tuple[dict[str, str], bool]:
    """A column mapping by name (case-insensitive): time from :data:`TIME_COLUMNS`, else a sample
    index from :data:`INDEX_COLUMNS`; ``acc_x..z``, ``gyr_x..z``, ``temp_c``. Returns the mapping
    and whether the time column is a sample index."""
    lower = {c.lower().strip(): c for c in columns}
    mapping: dict[str, str] = {}
    is_index = False
    for name in TIME_COLUMNS:
        if name in lower:
            mapping["t"] = lower[name]
            break
    else:
        for name in INDEX_COLUMNS:
            if name in lower:
                mapping["t"] = lower[name]
                is_index = True
                break
    for grp in ("acc", "gyr"):
        for ax in "xyz":
            key = f"{grp}_{ax}"
            if key in lower:
                mapping[key] = lower[key]
    if "temp_c" in lower:
        mapping["temp_c"] = lower["temp_c"]
    return mapping, is_index


def _columns(path: Path, fmt: str) -> list[str]:
    import polars as pl

    try:
        lazy = pl.scan_csv(path) if fmt == "csv" else pl.scan_parquet(path)
        return lazy.collect_schema().names()
    except (pl.exceptions.PolarsError, OSError) as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise InputError(f"{path}: not a readable {fmt} file: {first}") from None


def read_recording(
    path: Path,
    *,
    fmt: str | None = None,
    gyro_file: Path | None = None,
    sections: Path | None = None,
    mapping: Mapping[str, str] | None = None,
    time_unit: str | None = None,
    sample_rate_hz: float | None = None,
    acc_unit: str | None = None,
    gyr_unit: str | None = None,
    instance: int | None = None,
    topic: str | None = None,
    allow_extra: bool = False,
    check_rate: bool = True,
    extra: Mapping[str, Any] | None = None,
) -> IngestResult:
    """Read one recording with the reader of its format (see the module docstring).

    ``mapping=None`` for CSV/Parquet finds the columns by name (:func:`guess_mapping`; a sample
    index column needs ``sample_rate_hz``). ``extra`` are further reader options (``rails``,
    ``unit_check``, ``interpolate_gyro`` for imu_tk, ``temperature_topic`` for bags; the log
    formats, whose units are their own, take none of the first two). ``topic`` chooses the topic
    (message) of a log, ``instance`` the sensor instance of a ULog or DataFlash log. Errors are
    one line naming the file.
    """
    from strapcal import ingest

    if fmt is not None and fmt not in FORMATS:
        raise ConfigError(f"--format {fmt!r} is not known; use one of {', '.join(FORMATS)}")
    bag_dir = path.is_dir() and fmt in (None, "rosbag") and (path / "metadata.yaml").is_file()
    for opt, p in (("", path), ("--gyro-file ", gyro_file), ("--sections ", sections)):
        if p is path and bag_dir:
            continue
        if p is not None and p.is_dir():
            raise InputError(f"{opt}{p}: is a directory; give the recording file inside it")
        if p is not None and not p.is_file():
            raise InputError(f"{opt}{p}: no such file; check the path")
    fmt = fmt or guess_format(path, gyro_file=gyro_file)
    if gyro_file is not None and fmt != "imu_tk":
        raise ConfigError(
            f"--gyro-file is the gyro half of an imu_tk pair; it does not apply to --format {fmt}"
        )
    if topic is not None and fmt not in LOG_FORMATS:
        raise ConfigError(
            f"--topic chooses the topic of a log ({', '.join(LOG_FORMATS)}); it does not apply "
            f"to --format {fmt}"
        )
    if instance is not None and fmt not in INSTANCE_FORMATS:
        hint = "; choose the IMU with --topic" if fmt == "rosbag" else ""
        raise ConfigError(
            f"--instance chooses the sensor instance of a ulog or dataflash log; it does not "
            f"apply to --format {fmt}{hint}"
        )
    if instance is not None and instance < 0:
        raise ConfigError(f"--instance {instance}: give a sensor instance 0, 1, 2, ...")
    opts: dict[str, Any] = dict(extra or {})
    if fmt in LOG_FORMATS:
        temperature_topic = opts.pop("temperature_topic", None)
        for key in ("rails", "unit_check"):
            opts.pop(key, None)
        if opts:
            raise ConfigError(f"{', '.join(sorted(opts))} does not apply to --format {fmt}")
        for group, unit, own in (("acc", acc_unit, "m/s^2"), ("gyr", gyr_unit, "rad/s")):
            if unit is not None and unit != own:
                raise ConfigError(
                    f"{path}: a {fmt} log holds {group} in {own}, not {unit}; declare "
                    f"{group}={own} (or no unit)"
                )
        log_opts: dict[str, Any] = {
            "topic": topic,
            "sample_rate_hz": sample_rate_hz,
            "check_rate": check_rate,
        }
        if fmt == "rosbag":
            return ingest.read_rosbag(path, temperature_topic=temperature_topic, **log_opts)
        if fmt == "ulog":
            return ingest.read_ulog(path, instance=instance, **log_opts)
        return ingest.read_dataflash(path, instance=instance, **log_opts)
    if fmt in ("csv", "parquet"):
        reader = ingest.read_csv if fmt == "csv" else ingest.read_parquet
        unit = time_unit
        if mapping is None:
            guessed, is_index = _guessed(path, fmt)
            mapping = guessed
            if is_index and unit is None:
                unit = "index"
                if sample_rate_hz is None:
                    raise InputError(
                        f"{path}: time comes from the sample index {guessed['t']!r}; give "
                        "--sample-rate"
                    )
        return reader(
            path,
            mapping=dict(mapping),
            time_unit=unit or "s",
            sample_rate_hz=sample_rate_hz,
            acc_unit=acc_unit or "m/s^2",
            gyr_unit=gyr_unit or "deg/s",
            allow_extra=allow_extra,
            check_rate=check_rate,
            **opts,
        )
    if fmt == "imucal":
        if sample_rate_hz is None:
            raise ConfigError(
                "--sample-rate is required for imucal files (they carry a sample index, not "
                "time); imucal's example session is 102.4 Hz"
            )
        return ingest.read_imucal(
            path,
            sections=sections,
            sample_rate_hz=sample_rate_hz,
            acc_unit=acc_unit,
            gyr_unit=gyr_unit,
            check_rate=check_rate,
            **opts,
        )
    if gyro_file is None:
        raise ConfigError("--gyro-file is required for imu_tk (one file per sensor)")
    return ingest.read_imu_tk(
        path,
        gyro_file,
        time_unit=time_unit or "s",
        sample_rate_hz=sample_rate_hz,
        acc_unit=acc_unit or "counts",
        gyr_unit=gyr_unit or "counts",
        check_rate=check_rate,
        **opts,
    )


def recording_date(path: Path, result: IngestResult) -> tuple[str, str, str | None]:
    """The date of a recording read by :func:`read_recording`: ``(date, date_source, note)``.

    A log's own start time (:attr:`~strapcal.ingest.logs.LogResult.start_utc`, source
    ``recording``); a log whose clock gives none is ``unknown``. Files without a clock (CSV,
    Parquet, imucal, imu_tk) take their modification date (``file_mtime``), which is the
    recording's date only if the file was not copied or edited since: the note says so. Never
    the day it is read.
    """
    from strapcal.datasets import DATE_UNKNOWN
    from strapcal.ingest.logs import LogResult

    if isinstance(result, LogResult):
        if result.start_utc is not None:
            return result.start_utc, "recording", None
        return (
            DATE_UNKNOWN,
            "unknown",
            f"{path}: the log's clock gives no date (no GPS or wall-clock time); the date is "
            "recorded as unknown (give --date to set it)",
        )
    stamp = _dt.datetime.fromtimestamp(path.stat().st_mtime, tz=_dt.UTC).date().isoformat()
    return (
        stamp,
        "file_mtime",
        f"{path}: date {stamp} is the file's modification date (the file carries none); give "
        "--date if the recording is older",
    )


def _guessed(path: Path, fmt: str) -> tuple[dict[str, str], bool]:
    cols = _columns(path, fmt)
    mapping, is_index = guess_mapping(cols)
    if "t" not in mapping:
        raise InputError(
            f"{path}: no time column (found {cols}); name it one of {', '.join(TIME_COLUMNS)}, "
            f"or give a sample index ({', '.join(INDEX_COLUMNS)}) with --sample-rate"
        )
    return mapping, is_index
