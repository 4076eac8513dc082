"""Readers of raw recordings into the SAMPLES layout of ``datasets/<unit>/<session>/samples.parquet``.

Every format has a ``parse_*`` function that takes bytes (or an already read frame) and does no file
I/O, and a ``read_*`` wrapper that reads the file(s) first. All of them return an
:class:`IngestResult` whose ``samples`` frame has exactly the columns ``t, acc_x, acc_y, acc_z,
gyr_x, gyr_y, gyr_z, temp_c, step`` (SAMPLES without ``unit``/``session``): ``t`` in seconds from
the start of the recording, channels in their declared raw units (never converted), ``temp_c`` and
``step`` null where the file has none.

Time
----
``time_unit`` is ``s``, ``ms``, ``us`` or ``ns`` for a timestamp column (converted to seconds and
shifted so the first sample is at ``t = 0``), or ``index`` for a sample-index column
(``t = index / sample_rate_hz``, kept as is, so the index counts from the start of the recording).

Checks (see :mod:`strapcal.ingest.checks`): missing/extra columns, empty file, non-finite values,
strictly increasing time, declared rate against the timestamps (1 %), the resting accelerometer norm
against 1 g in the declared unit (with a sensor model's nominal conversion for raw units), counts
that look like SI data and SI-declared data that look like counts, samples at the rails
(warnings) -- only against rails that were declared (a sensor model's, or an ADC width), never
guessed from the unit.

The same readers serve ``strapcal import`` and the one-shot ``strapcal calibrate``;
:func:`model_options` turns a sensor model (or a declared ADC width) into their ``rails`` and
``unit_check`` options.
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import polars as pl

from strapcal.errors import InputError
from strapcal.ingest import checks
from strapcal.schemas import ACC, GYR, SAMPLES
from strapcal.sensors import ACC_UNITS, GYR_UNITS, SensorModel, declared_rails, rails_of_bits

__all__ = [
    "FERRARIS_SECTIONS",
    "SAMPLE_COLUMNS",
    "SECTIONS_SCHEMA",
    "TIME_UNITS",
    "IngestResult",
    "TimeUnit",
    "align_to",
    "finish_samples",
    "model_options",
    "parse_imu_tk",
    "parse_imucal",
    "parse_mapping",
    "parse_table",
    "read_csv",
    "read_imu_tk",
    "read_imucal",
    "read_parquet",
    "samples_from_frame",
]

TimeUnit = Literal["s", "ms", "us", "ns", "index"]
TIME_UNITS: dict[str, float] = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}

#: The columns of a session's samples.parquet, in order, with their dtypes.
SAMPLE_COLUMNS: dict[str, pl.DataType] = {
    k: v for k, v in SAMPLES.items() if k not in ("unit", "session")
}
_CHANNELS = (*ACC, *GYR)

#: The section table of a recording with labelled sections (sections.json).
SECTIONS_SCHEMA: dict[str, pl.DataType] = {
    "step": pl.Int32(),
    "label": pl.String(),
    "start": pl.Int64(),  # positional row index, inclusive
    "end": pl.Int64(),  # exclusive
}

#: Largest number of blocks (0.25 s each) the rest detection of the unit check looks at.
_REST_BLOCKS = 4000

#: imucal's Ferraris section labels in their canonical order; the ``step`` column is the index here.
FERRARIS_SECTIONS = ("x_p", "x_a", "y_p", "y_a", "z_p", "z_a", "x_rot", "y_rot", "z_rot")


@dataclass(frozen=True)
class IngestResult:
    """A parsed recording.

    Attributes
    ----------
    samples
        Columns :data:`SAMPLE_COLUMNS`, sorted by strictly increasing ``t``.
    sample_rate_hz
        The declared rate, or the timestamp rate when none was declared.
    raw_units
        ``{"acc", "gyr", "temp"}`` to the raw unit.
    sensor_model
        The sensor model the reader knows (e.g. ``si_rad`` for PX4 logs), else ``None``.
    sections
        :data:`SECTIONS_SCHEMA` frame for recordings with labelled sections, else ``None``.
    warnings
        Soft findings of the checks, one line each.
    """

    samples: pl.DataFrame
    sample_rate_hz: float
    raw_units: dict[str, str]
    sensor_model: str | None = None
    sections: pl.DataFrame | None = None
    warnings: tuple[str, ...] = field(default_factory=tuple)


def _check_unit(group: str, unit: str, source: str) -> None:
    allowed = ACC_UNITS if group == "acc" else GYR_UNITS
    if unit not in allowed:
        raise InputError(
            f"{source}: {group} unit {unit!r} is not known; use one of {', '.join(allowed)}"
        )


def model_options(
    model: SensorModel | None,
    *,
    raw_units: Mapping[str, str] | None = None,
    bits: int | None = None,
    signed: bool | None = None,
) -> dict[str, object]:
    """The ``rails`` and ``unit_check`` reader options that a declared sensor model (or ADC
    width) implies.

    Parameters
    ----------
    model
        The session's sensor model, or ``None``.
    raw_units
        ``{"acc", "gyr"}`` raw units; with ``bits``, the groups in ``counts`` get the rails.
    bits, signed
        A declared converter width and signedness (``strapcal import --bits/--signed``) for data
        without a model with rails.

    Returns
    -------
    dict
        ``rails`` (only declared ones; an empty mapping means no rails check) and, for a model
        in raw units, ``unit_check`` ``(offsets, raw units per g)`` (the mean of the per-axis
        scales: the unit check has a 30 % band).
    """
    rails = declared_rails(model)
    if bits is not None:
        if signed is None:
            raise InputError("--bits needs --signed or --unsigned (how the counts are coded)")
        if rails:
            raise InputError(
                f"--bits: sensor model {model.name if model else ''!r} already declares rails; "
                "give one or the other"
            )
        groups = [g for g in ("acc", "gyr") if (raw_units or {}).get(g) == "counts"]
        if not groups:
            raise InputError(
                "--bits applies to data in counts; declare --acc-unit/--gyr-unit counts"
            )
        rails = {g: rails_of_bits(bits, signed=signed) for g in groups}
    out: dict[str, object] = {"rails": rails}
    if model is not None and model.acc.raw_unit not in ("m/s^2", "g"):
        out["unit_check"] = (model.acc.offsets, float(np.mean(model.acc.scales)))
    return out


def parse_mapping(text: str) -> dict[str, str]:
    """Parse ``"t=time_ms,acc_x=ax,..."`` into ``{"t": "time_ms", "acc_x": "ax", ...}``."""
    out: dict[str, str] = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        key, sep, value = part.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise InputError(f"--mapping: {part!r} is not of the form target=column")
        out[key.strip()] = value.strip()
    return out


def finish_samples(
    frame: pl.DataFrame,
    *,
    source: str,
    sample_rate_hz: float | None,
    raw_units: Mapping[str, str],
    time_from_index: bool,
    check_rate: bool = True,
    rails: Mapping[str, tuple[float, float]] | None = None,
    unit_check: tuple[tuple[float, float, float], float] | None = None,
    sensor_model: str | None = None,
    sections: pl.DataFrame | None = None,
    warnings: Sequence[str] = (),
) -> IngestResult:
    """Run the checks on a frame with the SAMPLE_COLUMNS and pack an :class:`IngestResult`.

    Parameters
    ----------
    frame
        Columns :data:`SAMPLE_COLUMNS` (any order; cast to the contract dtypes here).
    time_from_index
        ``t`` was made from a sample index and ``sample_rate_hz``, so the timestamp rate check is
        skipped (it would only check the rate against itself).
    check_rate
        Refuse a declared rate that the timestamps contradict by more than 1 %.
    rails
        Declared raw output rails per channel group for the saturation warning; ``None`` or a
        group left out: no rails check (rails are never guessed from the unit).
    unit_check
        ``(offset, per_g)`` nominal conversion for raw units (counts, V, duty cycle); m/s^2 and
        g are always checked.
    """
    checks.check_numeric(
        frame.schema, columns={c: c for c in ("t", *_CHANNELS, "temp_c")}, source=source
    )
    frame = frame.select(
        [
            pl.col(c).cast(dtype) if c in frame.columns else pl.lit(None, dtype).alias(c)
            for c, dtype in SAMPLE_COLUMNS.items()
        ]
    )
    # One vectorised pass for the summary; the detailed (slower) checks run only to word an error.
    # A column sum is finite exactly when every value is (NaN and inf propagate); an overflowing
    # sum of finite values only sends us to the detailed check, which then finds nothing.
    n = frame.height
    step = max(1, n // 200_000)  # the median dt of a regular subsample of the steps
    stats = frame.select(
        pl.col("t").sum().alias("_t_sum"),
        pl.col("t").null_count().alias("_t_null"),
        pl.col("t").diff().min().alias("_dt_min"),
        pl.col("t").diff().gather_every(step, offset=1).median().alias("_dt_med"),
        *[pl.col(c).sum().alias(c) for c in (*_CHANNELS, "temp_c")],
        *[pl.col(c).null_count().alias(f"_{c}_null") for c in _CHANNELS],
    ).row(0, named=True)

    def finite(x: float | None) -> bool:
        return x is not None and math.isfinite(x)

    if (
        n == 0
        or stats["_t_null"]
        or not finite(stats["_t_sum"])
        or (n > 1 and not stats["_dt_min"] > 0)
    ):
        checks.check_time(frame["t"].to_numpy(), source=source)
    if any(stats[f"_{c}_null"] or not finite(stats[c]) for c in _CHANNELS):
        checks.check_finite(frame, columns=_CHANNELS, source=source)
    if stats["temp_c"] is not None and not math.isfinite(stats["temp_c"]):
        checks.check_finite(
            frame.filter(pl.col("temp_c").is_not_null()), columns=("temp_c",), source=source
        )
    notes = list(warnings)
    median_dt = stats["_dt_med"]
    if sample_rate_hz is None:
        if n < 2:
            raise InputError(f"{source}: one sample only, cannot infer a sample rate; declare one")
        sample_rate_hz = 1.0 / median_dt
        notes.append(
            f"{source}: no sample rate declared; using {sample_rate_hz:.6g} Hz from the "
            f"timestamps (median dt {median_dt * 1e3:.4g} ms)"
        )
    elif check_rate and not time_from_index and n > 1:
        checks.check_rate_median(median_dt, declared_hz=sample_rate_hz, source=source)
    # rest detection on at most _REST_BLOCKS blocks spread evenly over the recording
    window = checks.rest_window(sample_rate_hz)
    n_blocks = n // window
    if n_blocks > _REST_BLOCKS:
        chosen = np.linspace(0, n_blocks - 1, _REST_BLOCKS).astype(np.int64)
        rows = (chosen[:, None] * window + np.arange(window)).ravel()
        acc_rows = frame.select(pl.col(ACC).gather(rows))
        gyr_rows = frame.select(pl.col(GYR).gather(rows))
    else:
        acc_rows, gyr_rows = frame.select(ACC), frame.select(GYR)
    checks.check_counts_vs_si(
        acc_rows.to_numpy(),
        gyr_rows.to_numpy(),
        acc_unit=raw_units["acc"],
        gyr_unit=raw_units["gyr"],
        source=source,
        sample_rate_hz=sample_rate_hz,
    )
    offset, per_g = unit_check if unit_check is not None else ((0.0, 0.0, 0.0), None)
    if any(offset):
        acc_rows = acc_rows.select(pl.col(c) - o for c, o in zip(ACC, offset, strict=True))
    norm = acc_rows.select(
        (pl.col("acc_x") ** 2 + pl.col("acc_y") ** 2 + pl.col("acc_z") ** 2).sqrt()
    ).to_series()
    checks.check_units(
        norm.to_numpy(),
        unit=raw_units["acc"],
        source=source,
        sample_rate_hz=sample_rate_hz,
        per_g=per_g,
    )
    if rails:
        notes.extend(checks.check_rails(frame, rails=rails, source=source))
    return IngestResult(
        samples=frame,
        sample_rate_hz=float(sample_rate_hz),
        raw_units=dict(sorted({"temp": "degC", **raw_units}.items())),
        sensor_model=sensor_model,
        sections=sections,
        warnings=tuple(notes),
    )


def _time_expr(
    column: str, *, time_unit: str, sample_rate_hz: float | None, source: str
) -> pl.Expr:
    if time_unit == "index":
        if sample_rate_hz is None:
            raise InputError(
                f"{source}: time column {column!r} is a sample index; declare the sample rate "
                "(--sample-rate / sample_rate_hz)"
            )
        return (pl.col(column).cast(pl.Float64) / sample_rate_hz).alias("t")
    if time_unit not in TIME_UNITS:
        raise InputError(
            f"{source}: unknown time unit {time_unit!r}; use one of "
            f"{', '.join([*TIME_UNITS, 'index'])}"
        )
    t = pl.col(column).cast(pl.Float64) * TIME_UNITS[time_unit]
    return (t - t.first()).alias("t")


def samples_from_frame(
    frame: pl.DataFrame | pl.LazyFrame,
    *,
    source: str,
    mapping: Mapping[str, str] | None = None,
    time_unit: TimeUnit = "s",
    sample_rate_hz: float | None = None,
    acc_unit: str = "m/s^2",
    gyr_unit: str = "deg/s",
    allow_extra: bool = False,
    check_rate: bool = True,
    rails: Mapping[str, tuple[float, float]] | None = None,
    unit_check: tuple[tuple[float, float, float], float] | None = None,
    sensor_model: str | None = None,
) -> IngestResult:
    """Map a frame's columns to the SAMPLES layout and check it.

    Parameters
    ----------
    frame
        The file's columns as read, or a lazy scan of the file (then only the mapped columns are
        read, in one pass with the mapping).
    mapping
        Target column (``t``, ``acc_x`` ... ``gyr_z``, optional ``temp_c``, ``step``) to the file's
        column name. Targets not in it map to the column of the same name when present.
    time_unit
        Unit of the ``t`` source column, or ``index`` (then ``sample_rate_hz`` is required).
    sample_rate_hz
        Declared nominal rate; ``None`` infers it from the timestamps.
    acc_unit, gyr_unit
        Declared raw units of the channel groups.
    allow_extra
        Accept (and report) file columns that map to nothing.
    """
    _check_unit("acc", acc_unit, source)
    _check_unit("gyr", gyr_unit, source)
    mapping = dict(mapping or {})
    targets = ("t", *_CHANNELS, "temp_c", "step")
    for key in mapping:
        if key not in targets:
            raise InputError(
                f"{source}: mapping target {key!r} is not a samples column; use "
                f"{', '.join(targets)}"
            )
    schema = frame.collect_schema() if isinstance(frame, pl.LazyFrame) else frame.schema
    cols = schema.names()
    full = {k: mapping.get(k, k) for k in targets}
    required = [full[k] for k in ("t", *_CHANNELS)]
    optional = [full[k] for k in ("temp_c", "step") if k in mapping or full[k] in cols]
    hint = "; give a mapping such as t=time,acc_x=ax,... (--mapping)"
    notes = checks.check_columns(
        cols,
        required=[*required, *(o for o in optional if o in mapping.values())],
        used=[*required, *optional],
        source=source,
        allow_extra=allow_extra,
        hint=hint,
    )
    checks.check_numeric(
        schema, columns={k: full[k] for k in ("t", *_CHANNELS, "temp_c")}, source=source
    )
    exprs = [
        _time_expr(full["t"], time_unit=time_unit, sample_rate_hz=sample_rate_hz, source=source)
    ]
    exprs += [pl.col(full[c]).cast(pl.Float64).alias(c) for c in _CHANNELS]
    for c in ("temp_c", "step"):
        if full[c] in cols:
            exprs.append(pl.col(full[c]).alias(c))
    try:
        selected = frame.select(exprs)
        mapped = selected.collect() if isinstance(selected, pl.LazyFrame) else selected
    except pl.exceptions.InvalidOperationError as exc:
        raise InputError(
            f"{source}: non-numeric values in a mapped column ({_first_line(exc)})"
        ) from None
    if mapped.height == 0:
        raise InputError(f"{source}: no samples (the file is empty or has only a header)")
    return finish_samples(
        mapped,
        source=source,
        sample_rate_hz=sample_rate_hz,
        raw_units={"acc": acc_unit, "gyr": gyr_unit},
        time_from_index=time_unit == "index",
        check_rate=check_rate,
        rails=rails,
        unit_check=unit_check,
        sensor_model=sensor_model,
        warnings=notes,
    )


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def _read_table(
    data: bytes | str | Path, *, fmt: Literal["csv", "parquet"], source: str
) -> pl.DataFrame:
    src: io.BytesIO | str | Path = io.BytesIO(data) if isinstance(data, bytes) else data
    if isinstance(data, bytes) and not data.strip():
        raise InputError(f"{source}: the file is empty")
    try:
        if fmt == "csv":
            return pl.read_csv(src)
        return pl.read_parquet(src)
    except pl.exceptions.NoDataError:
        raise InputError(f"{source}: the file is empty") from None
    except FileNotFoundError:
        raise InputError(f"{source}: no such file") from None
    except Exception as exc:  # polars and pyarrow raise many kinds on corrupt files
        what = "CSV" if fmt == "csv" else "Parquet (truncated or corrupt?)"
        raise InputError(f"{source}: not a readable {what} file: {_first_line(exc)}") from None


def parse_table(
    data: bytes, *, fmt: Literal["csv", "parquet"], source: str, **options: object
) -> IngestResult:
    """Parse CSV or Parquet bytes with a column mapping (options of :func:`samples_from_frame`)."""
    return samples_from_frame(_read_table(data, fmt=fmt, source=source), source=source, **options)  # type: ignore[arg-type]


def _read_lazy(
    path: Path, *, fmt: Literal["csv", "parquet"], options: Mapping[str, object]
) -> IngestResult:
    source = str(path)
    if not path.is_file():
        raise InputError(f"{source}: no such file")
    if path.stat().st_size == 0:
        raise InputError(f"{source}: the file is empty")
    what = "CSV" if fmt == "csv" else "Parquet (truncated or corrupt?)"
    try:
        lazy = pl.scan_csv(path) if fmt == "csv" else pl.scan_parquet(path)
        return samples_from_frame(lazy, source=source, **options)  # type: ignore[arg-type]
    except InputError:
        raise
    except pl.exceptions.NoDataError:
        raise InputError(f"{source}: the file is empty") from None
    except (pl.exceptions.PolarsError, OSError) as exc:
        raise InputError(f"{source}: not a readable {what} file: {_first_line(exc)}") from None


def read_csv(path: str | Path, **options: object) -> IngestResult:
    """Read a CSV file with polars' own reader (options of :func:`samples_from_frame`).

    The file is scanned lazily, so only the mapped columns are parsed.
    """
    return _read_lazy(Path(path), fmt="csv", options=options)


def read_parquet(path: str | Path, **options: object) -> IngestResult:
    """Read a Parquet file with polars' own reader (options of :func:`samples_from_frame`)."""
    return _read_lazy(Path(path), fmt="parquet", options=options)


# --------------------------------------------------------------------------------------- imucal


def _parse_section_json(data: bytes, *, source: str, n: int) -> list[tuple[str, int, int]]:
    try:
        doc = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{source}: not valid JSON ({_first_line(exc)})") from None
    if not isinstance(doc, dict) or not doc:
        raise InputError(f"{source}: expected an object of sections {{label: {{start, end}}}}")
    out = []
    for label, sec in doc.items():
        if label not in FERRARIS_SECTIONS:
            raise InputError(
                f"{source}: unknown section {label!r}; imucal sections are "
                f"{', '.join(FERRARIS_SECTIONS)}"
            )
        if not isinstance(sec, dict) or not all(
            isinstance(sec.get(k), int) and not isinstance(sec.get(k), bool)
            for k in ("start", "end")
        ):
            raise InputError(
                f"{source}: section {label!r} needs integer 'start' and 'end', got {sec!r}"
            )
        a, b = sec["start"], sec["end"]
        if not 0 <= a < b <= n:
            raise InputError(
                f"{source}: section {label!r} [{a}, {b}) is outside the {n} samples of the recording"
            )
        out.append((label, a, b))
    out.sort(key=lambda s: s[1])
    for (l1, _, b1), (l2, a2, _) in zip(out, out[1:], strict=False):
        if a2 < b1:
            raise InputError(
                f"{source}: sections {l1!r} and {l2!r} overlap (end {b1} > start {a2})"
            )
    return out


def _sections_frame(sections: Sequence[tuple[str, int, int]]) -> pl.DataFrame:
    rows = sorted(sections, key=lambda s: FERRARIS_SECTIONS.index(s[0]))
    return pl.DataFrame(
        {
            "step": [FERRARIS_SECTIONS.index(s[0]) for s in rows],
            "label": [s[0] for s in rows],
            "start": [s[1] for s in rows],
            "end": [s[2] for s in rows],
        },
        schema=SECTIONS_SCHEMA,
    )


def parse_imucal(
    data: bytes,
    *,
    source: str,
    sample_rate_hz: float,
    sections_json: bytes | None = None,
    sections_source: str = "sections.json",
    acc_unit: str | None = None,
    gyr_unit: str | None = None,
    check_rate: bool = True,
    unit_check: tuple[tuple[float, float, float], float] | None = None,
    rails: Mapping[str, tuple[float, float]] | None = None,
) -> IngestResult:
    """Parse an imucal-style session CSV (with its section JSON, or an annotated ``part`` column).

    Two layouts are understood:

    - ``n_samples, gyr_x.., acc_x..`` with a separate section list ``{"x_p": {"start", "end"}, ...}``
      (positional, ``end`` exclusive); default units ``m/s^2`` and ``deg/s`` (imucal's example).
    - ``part, samples, acc_x.., gyr_x..`` (annotated: only the labelled sections, rows ordered by
      section label); rows are sorted by the ``samples`` index; default units ``counts``.

    ``t = index / sample_rate_hz``; ``step`` is the index of the section label in
    :data:`FERRARIS_SECTIONS` (null outside the sections). As the file has no timestamps, the
    declared rate is checked against the full-turn ``*_rot`` sections instead
    (:func:`~strapcal.ingest.checks.check_rotation_rate`).
    """
    frame = _read_table(data, fmt="csv", source=source)
    annotated = "part" in frame.columns
    index_col = "samples" if annotated else "n_samples"
    used = [index_col, *_CHANNELS] + (["part"] if annotated else [])
    checks.check_columns(frame.columns, required=used, source=source)
    if frame.height == 0:
        raise InputError(f"{source}: no samples (the file is empty or has only a header)")
    acc_unit = acc_unit or ("counts" if annotated else "m/s^2")
    gyr_unit = gyr_unit or ("counts" if annotated else "deg/s")
    _check_unit("acc", acc_unit, source)
    _check_unit("gyr", gyr_unit, source)
    notes: list[str] = []
    if annotated:
        if sections_json is not None:
            raise InputError(f"{source}: has a 'part' column; a separate section list is not used")
        bad = frame.filter(~pl.col("part").is_in(FERRARIS_SECTIONS))["part"].unique().to_list()
        if bad:
            raise InputError(
                f"{source}: unknown section label(s) {bad}; imucal sections are "
                f"{', '.join(FERRARIS_SECTIONS)}"
            )
        frame = frame.sort(index_col)
        step = pl.col("part").replace_strict(
            {lab: i for i, lab in enumerate(FERRARIS_SECTIONS)}, return_dtype=pl.Int32
        )
        idx = pl.int_range(pl.len(), dtype=pl.Int64)
        runs = (
            frame.with_columns(idx.alias("_i"))
            .with_columns(
                (pl.col("part") != pl.col("part").shift()).fill_null(True).cum_sum().alias("_run")
            )
            .group_by("_run", maintain_order=True)
            .agg(
                pl.col("part").first(),
                pl.col("_i").min().alias("a"),
                (pl.col("_i").max() + 1).alias("b"),
            )
        )
        labels = runs["part"].to_list()
        dup = sorted({lab for lab in labels if labels.count(lab) > 1})
        if dup:
            raise InputError(f"{source}: section(s) {dup} are not contiguous in the sample index")
        sections = list(zip(labels, runs["a"].to_list(), runs["b"].to_list(), strict=True))
    else:
        if sections_json is None:
            step = pl.lit(None, pl.Int32)
            sections = []
        else:
            sections = _parse_section_json(sections_json, source=sections_source, n=frame.height)
            lab = np.full(frame.height, -1, dtype=np.int32)
            for label, a, b in sections:
                lab[a:b] = FERRARIS_SECTIONS.index(label)
            step = pl.Series("step", lab).replace(-1, None).cast(pl.Int32)  # type: ignore[assignment]
    mapped = frame.select(
        _time_expr(index_col, time_unit="index", sample_rate_hz=sample_rate_hz, source=source),
        *(pl.col(c).cast(pl.Float64) for c in _CHANNELS),
        (step if isinstance(step, pl.Expr) else pl.lit(step)).alias("step"),
    )
    if check_rate:
        checks.check_rotation_rate(
            mapped.select(GYR).to_numpy(),
            sections=sections,
            declared_hz=sample_rate_hz,
            gyr_unit=gyr_unit,
            source=source,
        )
    return finish_samples(
        mapped,
        source=source,
        sample_rate_hz=sample_rate_hz,
        raw_units={"acc": acc_unit, "gyr": gyr_unit},
        time_from_index=True,
        check_rate=check_rate,
        rails=rails,
        unit_check=unit_check,
        sensor_model="si" if (acc_unit, gyr_unit) == ("m/s^2", "deg/s") else None,
        sections=_sections_frame(sections) if sections else None,
        warnings=notes,
    )


def read_imucal(
    path: str | Path, *, sections: str | Path | None = None, **options: object
) -> IngestResult:
    """Read an imucal-style CSV (and its section JSON) from disk; see :func:`parse_imucal`."""
    path = Path(path)
    data = _read_bytes(path)
    sec = _read_bytes(Path(sections)) if sections is not None else None
    return parse_imucal(
        data,
        source=str(path),
        sections_json=sec,
        sections_source=str(sections) if sections is not None else "sections.json",
        **options,  # type: ignore[arg-type]
    )


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a folder, not a file") from None


# --------------------------------------------------------------------------------------- imu_tk


def _parse_xyz_text(data: bytes, *, source: str) -> np.ndarray:
    """``t x y z`` per line (whitespace or comma separated; ``#``/``%`` comment lines skipped)."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{source}: not a text file ({exc.reason} at byte {exc.start})") from None
    lines = [
        ln
        for ln in text.replace(",", " ").splitlines()
        if ln.strip() and ln.lstrip()[0] not in "#%"
    ]
    if not lines:
        raise InputError(f"{source}: the file is empty (expected lines 't x y z')")
    tokens = " ".join(lines).split()
    if len(tokens) != 4 * len(lines):
        for i, ln in enumerate(lines):
            if len(ln.split()) != 4:
                raise InputError(
                    f"{source}: data line {i + 1} has {len(ln.split())} values, expected 4 "
                    f"('t x y z'): {ln.strip()[:60]!r}"
                )
    try:
        return np.array(tokens, dtype=np.float64).reshape(-1, 4)
    except ValueError as exc:
        raise InputError(f"{source}: non-numeric value ({_first_line(exc)})") from None


def align_to(
    t_ref: np.ndarray, t: np.ndarray, values: np.ndarray, *, source: str, what: str
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Bring ``values`` sampled at ``t`` onto the reference times ``t_ref``.

    Equal time vectors are used as they are; otherwise each column is linearly interpolated at the
    reference times, and reference samples outside ``[t[0], t[-1]]`` are dropped (never
    extrapolated).

    Returns
    -------
    keep, aligned, warnings
        Boolean mask of the kept reference samples, the aligned ``(n_kept, k)`` values, notes.
    """
    if t.shape == t_ref.shape and np.array_equal(t, t_ref):
        return np.ones(t_ref.size, dtype=bool), values, []
    if t.size < 2:
        raise InputError(f"{source}: {what} has {t.size} sample(s); cannot align it to the others")
    keep = (t_ref >= t[0]) & (t_ref <= t[-1])
    if not keep.any():
        raise InputError(
            f"{source}: {what} times [{t[0]:.6g}, {t[-1]:.6g}] do not overlap the reference "
            f"times [{t_ref[0]:.6g}, {t_ref[-1]:.6g}]"
        )
    tk = t_ref[keep]
    aligned = np.column_stack([np.interp(tk, t, values[:, j]) for j in range(values.shape[1])])
    notes = [f"{source}: {what} interpolated onto the reference timestamps"]
    dropped = int((~keep).sum())
    if dropped:
        notes.append(f"{source}: {dropped} sample(s) outside the {what} time span dropped")
    return keep, aligned, notes


def parse_imu_tk(
    acc: bytes,
    gyr: bytes,
    *,
    acc_source: str,
    gyr_source: str,
    time_unit: TimeUnit = "s",
    sample_rate_hz: float | None = None,
    acc_unit: str = "counts",
    gyr_unit: str = "counts",
    check_rate: bool = True,
    unit_check: tuple[tuple[float, float, float], float] | None = None,
    rails: Mapping[str, tuple[float, float]] | None = None,
    interpolate_gyro: bool = False,
) -> IngestResult:
    """Parse imu_tk-style files: one per sensor, ``t x y z`` per line, raw counts by default.

    Both files must carry the same timestamps (one sample clock); otherwise the error names both
    files and where they first differ. With ``interpolate_gyro`` the gyro is instead linearly
    interpolated at the accelerometer times (accelerometer samples outside the gyro's time span
    are dropped, with a warning).
    """
    _check_unit("acc", acc_unit, acc_source)
    _check_unit("gyr", gyr_unit, gyr_source)
    if time_unit == "index" or time_unit not in TIME_UNITS:
        raise InputError(f"{acc_source}: imu_tk time unit must be one of {', '.join(TIME_UNITS)}")
    a = _parse_xyz_text(acc, source=acc_source)
    g = _parse_xyz_text(gyr, source=gyr_source)
    scale = TIME_UNITS[time_unit]
    ta, tg = a[:, 0] * scale, g[:, 0] * scale
    checks.check_time(ta, source=acc_source)
    checks.check_time(tg, source=gyr_source)
    if not interpolate_gyro and not (ta.shape == tg.shape and np.array_equal(ta, tg)):
        if ta.size != tg.size:
            where = (
                f"{ta.size} vs {tg.size} samples, spans {a[0, 0]:.9g}..{a[-1, 0]:.9g} vs "
                f"{g[0, 0]:.9g}..{g[-1, 0]:.9g} {time_unit}"
            )
        else:
            i = int(np.argmax(ta != tg))
            where = f"first at sample {i}: t={a[i, 0]:.9g} vs {g[i, 0]:.9g} {time_unit}"
        raise InputError(
            f"{acc_source} and {gyr_source}: the accelerometer and gyro timestamps differ "
            f"({where}); record both on one sample clock, or resample the gyro onto the "
            "accelerometer times (--interpolate-gyro)"
        )
    keep, gv, notes = align_to(ta, tg, g[:, 1:], source=gyr_source, what="gyro")
    t0 = ta[keep][0]
    frame = pl.DataFrame(
        {
            "t": ta[keep] - t0,
            **{c: a[keep, 1 + j] for j, c in enumerate(ACC)},
            **{c: gv[:, j] for j, c in enumerate(GYR)},
        }
    )
    return finish_samples(
        frame,
        source=acc_source,
        sample_rate_hz=sample_rate_hz,
        raw_units={"acc": acc_unit, "gyr": gyr_unit},
        time_from_index=False,
        check_rate=check_rate,
        rails=rails,
        unit_check=unit_check,
        warnings=notes,
    )


def read_imu_tk(acc_path: str | Path, gyr_path: str | Path, **options: object) -> IngestResult:
    """Read the two imu_tk files from disk; see :func:`parse_imu_tk`."""
    acc_path, gyr_path = Path(acc_path), Path(gyr_path)
    return parse_imu_tk(
        _read_bytes(acc_path),
        _read_bytes(gyr_path),
        acc_source=str(acc_path),
        gyr_source=str(gyr_path),
        **options,  # type: ignore[arg-type]
    )
