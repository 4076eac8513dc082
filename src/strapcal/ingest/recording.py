"""One entry point to every reader: a recording file (or the imu_tk pair) to an IngestResult.

``strapcal import`` and ``strapcal calibrate`` both read through :func:`read_recording`, so the
one-shot command accepts exactly what a project can import: CSV and Parquet (columns found by
name, see :func:`guess_mapping`), imucal files with their sections, the imu_tk accelerometer +
gyro pair, and PX4 ULog logs.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from strapcal.errors import ConfigError, InputError
from strapcal.ingest.readers import IngestResult

__all__ = ["FORMATS", "INDEX_COLUMNS", "TIME_COLUMNS", "guess_format", "guess_mapping",
           "read_recording"]  # fmt: skip

#: The formats :func:`read_recording` reads.
FORMATS = ("csv", "parquet", "imucal", "imu_tk", "ulog")
#: Column names taken for time (seconds) when no mapping names it, in order of preference.
TIME_COLUMNS = ("t", "time", "time_s", "timestamp")
#: Column names taken for a sample index (timed with the sample rate).
INDEX_COLUMNS = ("n_samples", "sample", "samples", "index", "sample_index")


def guess_format(path: Path, *, gyro_file: Path | None = None) -> str:
    """The format of ``path`` from its suffix (``imu_tk`` when a gyro file is paired with it)."""
    if gyro_file is not None:
        return "imu_tk"
    suffix = path.suffix.lower()
    if suffix in (".parquet", ".pq"):
        return "parquet"
    if suffix in (".csv",):
        return "csv"
    if suffix == ".ulg":
        return "ulog"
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
    allow_extra: bool = False,
    check_rate: bool = True,
    extra: Mapping[str, Any] | None = None,
) -> IngestResult:
    """Read one recording with the reader of its format (see the module docstring).

    ``mapping=None`` for CSV/Parquet finds the columns by name (:func:`guess_mapping`; a sample
    index column needs ``sample_rate_hz``). ``extra`` are further reader options (``rails``,
    ``unit_check``). Errors are one line naming the file.
    """
    from strapcal import ingest

    for opt, p in (("", path), ("--gyro-file ", gyro_file), ("--sections ", sections)):
        if p is not None and p.is_dir():
            raise InputError(f"{opt}{p}: is a directory; give the recording file inside it")
        if p is not None and not p.is_file():
            raise InputError(f"{opt}{p}: no such file; check the path")
    fmt = fmt or guess_format(path, gyro_file=gyro_file)
    if fmt not in FORMATS:
        raise ConfigError(f"--format {fmt!r} is not known; use one of {', '.join(FORMATS)}")
    if gyro_file is not None and fmt != "imu_tk":
        raise ConfigError(
            f"--gyro-file is the gyro half of an imu_tk pair; it does not apply to --format {fmt}"
        )
    opts: dict[str, Any] = dict(extra or {})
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
        )
    if fmt == "imu_tk":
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
    return ingest.read_ulog(
        path, instance=instance, sample_rate_hz=sample_rate_hz, check_rate=check_rate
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
