"""Input checks of raw sample frames, with the numbers in every message.

Every check is vectorised (numpy/polars over whole columns), so ingest runs close to the speed of a
plain file read. Hard failures raise :class:`~strapcal.errors.InputError` (one line naming the file,
the row and the values); soft findings (samples at the rails, ignored rows) are returned as warning
strings that the readers collect in :class:`~strapcal.ingest.readers.IngestResult`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import polars as pl

from strapcal.errors import InputError
from strapcal.models import G0
from strapcal.schemas import ACC, GYR

__all__ = [
    "RATE_TOLERANCE",
    "ROTATION_TOLERANCE",
    "check_columns",
    "check_counts_vs_si",
    "check_finite",
    "check_numeric",
    "check_rails",
    "check_rate",
    "check_rate_median",
    "check_rotation_rate",
    "check_time",
    "check_units",
    "infer_rate",
    "rest_acc_norm",
    "rest_window",
]

#: Largest accepted relative difference between the declared and the timestamp sample rate.
RATE_TOLERANCE = 0.01
#: Largest accepted relative difference of an integrated full-turn rotation from 360 deg.
ROTATION_TOLERANCE = 0.10
#: Accepted ratio of the resting accelerometer norm to 1 g in the declared unit.
_NORM_BAND = (0.7, 1.3)


def check_columns(
    available: Sequence[str],
    *,
    required: Sequence[str],
    used: Sequence[str] | None = None,
    source: str,
    allow_extra: bool = False,
    hint: str = "",
) -> list[str]:
    """Refuse missing columns; refuse (or, with ``allow_extra``, report) unused ones.

    Parameters
    ----------
    available
        The columns the file has.
    required
        Columns that must be present.
    used
        Every column the reader consumes (``required`` plus optional ones present); columns of the
        file outside it are *extra*. ``None`` means ``required``.
    source
        The file name for the message.
    allow_extra
        Report extra columns as a warning instead of refusing them.
    hint
        Appended to the message (e.g. how to give a column mapping).

    Returns
    -------
    list of str
        Warnings (extra columns, when allowed).
    """
    have = list(available)
    missing = [c for c in required if c not in have]
    if missing:
        raise InputError(
            f"{source}: missing column(s) {', '.join(repr(c) for c in missing)}; "
            f"the file has {', '.join(repr(c) for c in have) or 'no columns'}{hint}"
        )
    consumed = set(required if used is None else used)
    extra = [c for c in have if c not in consumed]
    if extra and not allow_extra:
        raise InputError(
            f"{source}: extra column(s) {', '.join(repr(c) for c in extra)} are not mapped to "
            f"any channel (the file has {', '.join(repr(c) for c in have)}); map them or allow "
            "extra columns"
        )
    return [f"{source}: ignored extra column(s) {', '.join(extra)}"] if extra else []


def check_time(t: np.ndarray, *, source: str, offset: int = 0) -> None:
    """Refuse an empty, non-finite, non-monotonic or duplicated time column.

    ``offset`` is added to the row numbers in messages (e.g. 1 for a header line).
    """
    if t.size == 0:
        raise InputError(f"{source}: no samples (the file is empty or has only a header)")
    bad = ~np.isfinite(t)
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(
            f"{source}: {int(bad.sum())} non-finite time value(s), first at row {i + offset} "
            f"(t={t[i]!r}); drop or fix those rows"
        )
    if t.size < 2:
        return
    dt = np.diff(t)
    nonpos = dt <= 0
    if nonpos.any():
        i = int(np.argmax(nonpos)) + 1
        kind = "duplicated" if dt[i - 1] == 0 else "decreasing"
        raise InputError(
            f"{source}: time is not strictly increasing: {kind} at row {i + offset} "
            f"(t={t[i]:.9g} s after t={t[i - 1]:.9g} s at row {i - 1 + offset}); "
            f"{int(nonpos.sum())} such row(s) in all; sort the file or drop duplicates"
        )


def infer_rate(t: np.ndarray) -> tuple[float, float]:
    """``(rate_hz, median_dt_s)`` from strictly increasing times (at least two samples)."""
    if t.size < 2:
        raise ValueError("need at least two samples to infer a sample rate")
    median_dt = float(np.median(np.diff(t)))
    return 1.0 / median_dt, median_dt


def check_rate(
    t: np.ndarray, *, declared_hz: float, source: str, tolerance: float = RATE_TOLERANCE
) -> float:
    """Refuse a declared sample rate that the timestamps contradict by more than ``tolerance``.

    The timestamp rate is ``1 / median(dt)``, robust to dropped samples and gaps.

    Returns
    -------
    float
        The timestamp rate in Hz.
    """
    if t.size < 2:
        return declared_hz
    return check_rate_median(
        float(np.median(np.diff(t))), declared_hz=declared_hz, source=source, tolerance=tolerance
    )


def check_rate_median(
    median_dt: float, *, declared_hz: float, source: str, tolerance: float = RATE_TOLERANCE
) -> float:
    """:func:`check_rate` given the median time step (s) already computed."""
    rate = 1.0 / median_dt
    if abs(rate / declared_hz - 1.0) > tolerance:
        raise InputError(
            f"{source}: declared {declared_hz:g} Hz but timestamps give {rate:.4g} Hz "
            f"(median dt {median_dt * 1e3:.4g} ms); fix sample_rate_hz in session.yaml "
            "(or the --sample-rate / --time-unit option)"
        )
    return rate


def check_numeric(
    schema: Mapping[str, pl.DataType], *, columns: Mapping[str, str], source: str
) -> None:
    """Refuse a time or channel column whose type is not a number (Boolean, date, list ...).

    ``columns`` maps each samples column (``t``, ``gyr_x`` ...) to the file's column that feeds it.
    Text columns pass here: their values are parsed as numbers later and a value that is not one
    is refused then; an all-missing (Null) column is refused by :func:`check_finite`.
    """
    for target, column in columns.items():
        dtype = schema.get(column)
        if dtype is None or dtype.is_numeric() or dtype in (pl.String, pl.Null):
            continue
        feeds = "" if target == column else f" (mapped to {target})"
        raise InputError(
            f"{source}: column {column!r}{feeds} holds {dtype} values, not numbers; "
            "write the channel as numbers (or map another column)"
        )


def check_finite(frame: pl.DataFrame, *, columns: Sequence[str], source: str) -> None:
    """Refuse NaN or infinite values (nulls too) in ``columns``: count, first row and values."""
    cols = [c for c in columns if c in frame.columns]
    if not cols or frame.height == 0:
        return
    bad_expr = pl.any_horizontal(
        [pl.col(c).is_null() | ~pl.col(c).is_finite() for c in cols]
    ).alias("_bad")
    bad = frame.select(bad_expr).to_series()
    n_bad = int(bad.sum())
    if n_bad == 0:
        return
    i = int(bad.arg_max() or 0)
    row = frame.row(i, named=True)
    values = ", ".join(f"{c}={row[c]}" for c in cols if row[c] is None or not math.isfinite(row[c]))
    raise InputError(
        f"{source}: {n_bad} row(s) with NaN, inf or missing values, first at row {i} "
        f"({values}); drop or fix those rows"
    )


def check_rails(
    frame: pl.DataFrame, *, rails: Mapping[str, tuple[float, float]], source: str
) -> list[str]:
    """Count samples at the output rails, per channel (warnings, not errors).

    A sample *beyond* a declared rail cannot come from the sensor: the declaration is wrong, and
    that is an error naming the channel, the rails and the extreme value.

    Parameters
    ----------
    rails
        Channel group (``"acc"``/``"gyr"``) to ``(low, high)`` raw rails.

    Raises
    ------
    InputError
        A sample outside its declared rails.
    """
    for group, (lo, hi) in rails.items():
        cols = [c for c in (ACC if group == "acc" else GYR) if c in frame.columns]
        if not cols or frame.height == 0:
            continue
        ext = frame.select(
            [pl.col(c).min().alias(f"{c}_min") for c in cols]
            + [pl.col(c).max().alias(f"{c}_max") for c in cols]
        ).row(0, named=True)
        for c in cols:
            if ext[f"{c}_min"] < lo or ext[f"{c}_max"] > hi:
                raise InputError(
                    f"{source}: {c} reaches {ext[f'{c}_min']:g}..{ext[f'{c}_max']:g}, outside the "
                    f"declared rails [{lo:g}, {hi:g}]: the sensor model's rails (or bits/signedness) "
                    "do not fit this data; fix them"
                )
    exprs = []
    for group, (lo, hi) in rails.items():
        for c in ACC if group == "acc" else GYR:
            if c in frame.columns:
                exprs.append(((pl.col(c) <= lo) | (pl.col(c) >= hi)).sum().alias(c))
    if not exprs or frame.height == 0:
        return []
    counts = frame.select(exprs).row(0, named=True)
    hits = {c: int(n) for c, n in counts.items() if n}
    if not hits:
        return []
    detail = ", ".join(f"{c}: {n}" for c, n in hits.items())
    return [f"{source}: samples at the rails (saturated) per channel: {detail}"]


def rest_window(sample_rate_hz: float) -> int:
    """Block length (samples) of the rest detection: 0.25 s, at least 8 samples."""
    return max(8, int(round(0.25 * sample_rate_hz)))


def rest_acc_norm(acc: np.ndarray, *, window: int) -> float:
    """Median accelerometer norm over the quietest stretch of a recording.

    ``acc`` is ``(n, 3)`` samples or their ``(n,)`` norms. The norm series is cut into blocks of ``window`` samples; the blocks whose norm standard
    deviation is in the lowest tenth are "at rest", and the median of their norms is returned.
    """
    norm = np.sqrt(np.einsum("ij,ij->i", acc, acc)) if acc.ndim == 2 else acc
    w = max(1, min(window, norm.size))
    nb = norm.size // w
    blocks = norm[: nb * w].reshape(nb, w)
    std = blocks.std(axis=1)
    k = max(1, nb // 10)
    quiet = np.argpartition(std, k - 1)[:k]
    return float(np.median(blocks[quiet]))


_LOOKS_LIKE: tuple[tuple[str, float], ...] = (
    ("m/s^2", G0),
    ("g", 1.0),
    ("mg", 1000.0),
    *((f"counts at {s} LSB/g", float(s)) for s in (256, 512, 1024, 2048, 4096, 8192, 16384)),
)


def check_units(
    acc: np.ndarray,
    *,
    unit: str,
    source: str,
    sample_rate_hz: float,
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0),
    per_g: float | None = None,
) -> float | None:
    """Check that the resting accelerometer norm is about 1 g in the declared unit.

    Parameters
    ----------
    acc
        ``(n, 3)`` raw accelerometer samples, or their ``(n,)`` norms.
    unit
        The declared raw unit (``m/s^2``, ``g``, or a raw unit with ``per_g`` given).
    sample_rate_hz
        Sets the block length of the rest detection (0.25 s, at least 8 samples).
    offset, per_g
        Nominal conversion ``(raw - offset) / per_g`` for raw units (counts, V, duty cycle) of a
        known sensor model; without ``per_g`` raw units are not checked.

    Returns
    -------
    float or None
        The resting norm in the declared unit, or ``None`` when the unit cannot be checked.
    """
    expected = {"m/s^2": G0, "g": 1.0}.get(unit, per_g)
    if expected is None or acc.shape[0] == 0:
        return None
    if any(offset) and acc.ndim != 2:
        raise ValueError("check_units: an offset needs the (n, 3) samples, not their norms")
    x = acc - np.asarray(offset, dtype=float) if any(offset) else acc
    norm = rest_acc_norm(x, window=rest_window(sample_rate_hz))
    ratio = norm / expected
    if _NORM_BAND[0] <= ratio <= _NORM_BAND[1]:
        return norm
    best = min(_LOOKS_LIKE, key=lambda kv: abs(math.log(max(norm, 1e-300) / kv[1])))
    if _NORM_BAND[0] <= norm / best[1] <= _NORM_BAND[1]:
        looks = f"looks like {best[0]}, not {unit}"
    else:
        looks = "matches no known accelerometer unit"
    raise InputError(
        f"{source}: median |acc| at rest is {norm:.3g} ({ratio:.3g} g if the unit were {unit}): "
        f"{looks}; fix the declared acc unit (raw_units.acc / --acc-unit)"
    )


#: Fraction of non-integer values above which "counts" are not counts.
_NON_INTEGER = 0.5
#: Fraction of integer values above which SI-declared data are taken for counts.
_ALL_INTEGER = 0.99
#: Median magnitudes beyond which integer SI-declared data cannot be physical: acc in its unit
#: (m/s^2 or g: 100 g or more), gyro in deg/s.
_SI_MAX = {"m/s^2": 100.0 * G0, "g": 100.0, "deg/s": 1000.0, "rad/s": 1000.0 * math.pi / 180.0}


def _integer_fraction(x: np.ndarray) -> float:
    return float(np.mean(x == np.round(x))) if x.size else 1.0


def check_counts_vs_si(
    acc: np.ndarray,
    gyr: np.ndarray,
    *,
    acc_unit: str,
    gyr_unit: str,
    source: str,
    sample_rate_hz: float,
) -> None:
    """Refuse counts that look like SI data, and SI-declared data that look like counts.

    Counts are integer converter outputs. Accelerometer data declared ``counts`` whose values
    are mostly (over half) non-integer and whose median norm at rest is about 1 g in m/s^2 or
    in g are physical data declared with the wrong unit. The other way round, data declared in
    m/s^2, g, deg/s or rad/s whose values are (over 99 %) integers with a median magnitude
    beyond any physical reading at rest (100 g, 1000 deg/s) are raw counts.

    Parameters
    ----------
    acc, gyr
        ``(n, 3)`` raw samples (a subsample is enough).
    acc_unit, gyr_unit
        The declared raw units.
    sample_rate_hz
        Sets the block length of the rest detection.
    """
    if acc_unit == "counts" and acc.size and _integer_fraction(acc) < 1.0 - _NON_INTEGER:
        norm = rest_acc_norm(acc, window=rest_window(sample_rate_hz))
        looks = [u for u, g in (("m/s^2", G0), ("g", 1.0)) if _in_band(norm / g)]
        if looks:
            pct = 100.0 * (1.0 - _integer_fraction(acc))
            raise InputError(
                f"{source}: acc declared in counts but {pct:.0f} % of the values are not "
                f"integers and the median |acc| at rest is {norm:.4g}: looks like {looks[0]}, "
                "not counts; fix the declared acc unit (raw_units.acc / --acc-unit)"
            )
    for group, unit, x in (("acc", acc_unit, acc), ("gyr", gyr_unit, gyr)):
        if unit not in _SI_MAX or not x.size or _integer_fraction(x) < _ALL_INTEGER:
            continue
        size = float(np.median(np.sqrt(np.einsum("ij,ij->i", x, x))))
        if size > _SI_MAX[unit]:
            raise InputError(
                f"{source}: {group} declared in {unit} but the values are integers with a "
                f"median magnitude of {size:.6g}: these look like raw counts; declare "
                f"--{group}-unit counts (raw_units.{group}) and a --sensor-model NAME|FILE"
            )


def _in_band(ratio: float) -> bool:
    return _NORM_BAND[0] <= ratio <= _NORM_BAND[1]


def check_rotation_rate(
    gyr: np.ndarray,
    *,
    sections: Sequence[tuple[str, int, int]],
    declared_hz: float,
    gyr_unit: str,
    source: str,
    tolerance: float = ROTATION_TOLERANCE,
) -> float | None:
    """Check a declared rate against full-turn rotation sections (imucal ``x_rot`` ...).

    A recording that carries a sample index instead of timestamps cannot be checked by its
    timestamps; but each ``<axis>_rot`` section is one full turn about that axis, so the gyro
    integrated at the declared rate must give about 360 deg. With the rate wrong by a factor
    ``k`` the angle is off by ``1/k`` (the 204.8 vs 102.4 Hz mistake gives 180 deg).

    Parameters
    ----------
    gyr
        ``(n, 3)`` gyro samples in ``gyr_unit`` (``deg/s`` or ``rad/s``; others are not checked).
    sections
        ``(label, start, end)`` positional, ``end`` exclusive; labels ``x_rot``/``y_rot``/``z_rot``
        are used.

    Returns
    -------
    float or None
        The median integrated angle (deg), or ``None`` when nothing could be checked.
    """
    to_deg = {"deg/s": 1.0, "rad/s": 180.0 / math.pi}.get(gyr_unit)
    rots = [(lab, a, b) for lab, a, b in sections if lab in ("x_rot", "y_rot", "z_rot")]
    if to_deg is None or not rots:
        return None
    angles = []
    for lab, a, b in rots:
        axis = "xyz".index(lab[0])
        angles.append(abs(float(gyr[a:b, axis].sum())) * to_deg / declared_hz)  # rectangle rule
    med = float(np.median(angles))
    if abs(med / 360.0 - 1.0) > tolerance:
        implied = declared_hz * med / 360.0
        raise InputError(
            f"{source}: declared {declared_hz:g} Hz but the rotation sections "
            f"({', '.join(r[0] for r in rots)}) integrate to {med:.1f} deg (median) instead of "
            f"one full turn (360 deg): the gyro data imply {implied:.4g} Hz; fix sample_rate_hz "
            "in session.yaml (or --sample-rate)"
        )
    return med
