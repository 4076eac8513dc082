"""Segment detection: static poses, rate plateaus and rotations of one recording session.

Method
------
1. Raw channels are converted to g and deg/s, so thresholds mean the same for duty cycle,
   volts, counts and SI data: with the sensor model's nominal conversion
   (:mod:`strapcal.sensors`) where the session declares one; else with the raw unit where it is
   physical (``m/s^2``, ``g``; ``deg/s``, ``rad/s``; offset 0); else from the data, with no prior
   on offset or scale. The windows where the raw accelerometer is quiet (steps 2-3 on the raw
   data: a variance ratio to the noise floor does not depend on offset or scale) have means on
   a sphere about the offset: a least-squares sphere through the means of those runs gives the
   offset (centre) and the scale (radius, 1 g); with too few distinct poses for a centre (the
   means do not span three dimensions) the offset is 0 and the median ``|acc|`` is 1 g
   (``data_norm``). The gyro's offset is its median raw output where both triads are quiet; its
   scale stays unknown, so gyro thresholds are in raw units: the smallest is half the raw
   quantisation step instead of ``gyr_floor_dps``, and the turning threshold is
   ``min_rate_noise_factor`` times the per-axis rest standard deviation instead of
   ``min_rate_dps``. :class:`SegmentResult` records the conversion used and where it came from
   (``acc_conversion``/``gyr_conversion``). The same motion recorded in SI units, signed counts
   or unsigned counts gives the same static intervals. Saturation is judged only against rails
   the sensor model declares, never guessed from the data.
2. The centred moving variance over ``window_s`` (summed over the three axes of a triad) is
   computed with cumulative sums (O(n), no loop over samples).
3. The noise floor of each triad's moving variance is estimated robustly and independently of the
   recording length: either from the initial rest period where the protocol declares one
   (``options.initial_rest_s``: median over that period), or by iterated clipping of the
   moving-variance distribution (from its 5 % quantile, ``f <- median(v[v <= 3 f])``, which settles
   on the lowest populated cluster, i.e. the rest noise; a quantile-type statistic, so a recording
   made longer with the same mix of still and moving time gives the same value). The threshold is
   ``threshold_factor`` times that floor (variance ratio), but never below
   ``acc_floor_g^2``/``gyr_floor_dps^2`` (noise-free or heavily quantised data). In a *free*
   hand-held session (protocol option ``free_poses``) the poses are held by hand, and the hand's
   tremor, not the sensor noise, sets the gyro's still level: the gyro threshold is at least
   ``threshold_factor`` times the median gyro moving variance over the samples after the initial
   rest where the accelerometer is quiet (``threshold_source`` gets ``+held``).
4. A sample is *quiet* for the gyro when its moving variance is below the gyro threshold plus
   ``(rate_rel_tol * |w - w_rest|)^2`` (a rate table's wobble grows with the rate). Runs of quiet
   gyro whose mean rate differs from the rest level ``w_rest`` (median gyro output over the quiet
   samples) by more than ``min_rate_dps`` are **rate plateaus**; the others are split further
   where the accelerometer is quiet too into **static** segments.
5. Every static/rate segment is trimmed by ``margin_s`` at each end so slews do not leak in;
   segments shorter than ``min_static_s`` after trimming are kept as rejected ``too_short`` rows
   (runs shorter than one window are ignored as flicker).
6. The motion between two consecutive static segments is a **rotation**; its gyro output minus
   the mean of the neighbouring stills' output is integrated (trapezoid) to an angle vector.
   Where the motion holds several turns with no still between them (or runs to the start or end
   of the recording), it is split into the spans where the window-mean rate exceeds
   ``min_rate_dps``; consecutive spans about the same axis (angle vectors within about 37 deg)
   are strokes of one turn (a re-grip pause) and are merged. In a free hand-held session the
   motion between two stills is always one rotation (a free motion, whatever its axes). Rate
   plateaus are segments of their own only when the protocol has rate steps; otherwise a steady
   turn is part of a rotation. A rotation during which a sample touches a declared rail is
   rejected ``saturated``: its gyro output cannot be integrated.
7. Segments are matched to protocol steps (:mod:`strapcal.segment.match`). The nominal conversion
   can be far from a real unit's (the reference paper's ADXL202 reads 0.2-0.3 g off at 0 g), so a
   static pose's nominal direction may lie more than ``gravity_tol_deg`` from its commanded
   gravity while another pose is nearly as close. The matched still poses therefore give a
   per-axis affine correction of the nominal acceleration (offset and scale, least squares
   against the commanded gravity; only for an axis with at least three such poses whose commanded
   components span 1 g), and the matching is repeated with the corrected directions until the
   matched pairs stop changing (at most :data:`_REFINE_PASSES` times). Corrected directions are
   off by misalignment and mount errors only (a few degrees), so a few mg of bias cannot move a
   pose across the tolerance. Rejected segments get a reason: ``too_short``, ``saturated`` (a
   sample at the sensor model's rails),
   ``moving`` (the trimmed segment's own variance exceeds ``moving_factor`` times the threshold:
   slow creep that windows do not see), ``unmatched`` or ``duplicate`` (a further segment
   compatible with a step that another segment matched better). Without a gyro scale
   (step 1) no commanded rate or angle can be checked: rate plateaus match no step and any
   rotation is compatible with any rotation step.
   A free hand-held session is not aligned to its nominal steps: the first usable static segment
   is the initial rest (whatever its length; step 0), every later one is pose ``k`` (label
   ``pose k``, the ``k``-th nominal pose step, the last one beyond the nominal count), and the
   rotation between two consecutive ones is ``move k``; nothing is ``duplicate``, only
   rotations not between two consecutive poses are ``unmatched``.

A recording with no usable segment is not an error here: its rows (possibly none) carry the
reasons, and the fits downstream raise :class:`~strapcal.errors.FitError` naming what is missing.
Unusable *input* (missing columns, non-finite values, time not increasing, too few samples, raw
units contradicting the sensor model) raises :class:`~strapcal.errors.InputError`.

Output columns beyond the SEGMENTS contract: ``rot_angle_x_deg``, ``rot_angle_y_deg``,
``rot_angle_z_deg`` (integrated, bias-corrected gyro angle vector of a rotation, nominal deg),
``rot_angle_deg`` (its component about the dominant axis; the angles are null when the gyro's
scale is unknown), ``rot_axis`` (``x``/``y``/``z``) and ``label`` (the matched step's label).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any, Literal

import numpy as np
import polars as pl
from numpy.typing import NDArray

from strapcal.errors import ConfigError, InputError
from strapcal.models import G0
from strapcal.protocols.model import Protocol, Step
from strapcal.schemas import ACC, AXES, GYR, SEGMENTS
from strapcal.segment.match import MATCH_WEIGHT, align
from strapcal.segment.stats import NEffMethod, effective_sample_sizes, moving_mean_var
from strapcal.sensors import SensorModel

__all__ = [
    "PROTOCOL_SCALING",
    "SEGMENT_COLUMNS",
    "SegmentParams",
    "SegmentResult",
    "detect_segments",
    "robust_floor",
]

Array = NDArray[np.float64]
ThresholdMode = Literal["auto", "robust", "initial_rest", "fixed"]

#: Extra columns written beside the SEGMENTS contract (see module docstring).
EXTRA_COLUMNS: dict[str, pl.DataType] = {
    "rot_angle_x_deg": pl.Float64(),
    "rot_angle_y_deg": pl.Float64(),
    "rot_angle_z_deg": pl.Float64(),
    "rot_angle_deg": pl.Float64(),
    "rot_axis": pl.String(),
    "label": pl.String(),
}
SEGMENT_COLUMNS: dict[str, pl.DataType] = {**SEGMENTS, **EXTRA_COLUMNS}

_UNUSABLE_PENALTY = 2.0
#: Largest number of matching passes with the per-axis corrected acceleration (step 7).
_REFINE_PASSES = 3
#: An axis is corrected only with this many matched still poses spanning ``_REFINE_SPAN`` (g).
_REFINE_MIN_POSES = 3
_REFINE_SPAN = 1.0


#: :meth:`SegmentParams.for_protocol`: largest fraction of the protocol's shortest still or rate
#: step that each duration setting may take.
PROTOCOL_SCALING: dict[str, float] = {"window_s": 0.2, "margin_s": 0.1, "min_static_s": 0.3}


@dataclass(frozen=True)
class SegmentParams:
    """Settings of :func:`detect_segments` (validated on construction).

    Attributes
    ----------
    window_s
        Moving-variance window (0.25-0.5 s is typical). With the defaults a still period loses
        about ``window_s / 2 + margin_s`` at each end, so the reference paper's 1 s poses keep
        0.55 s (above ``min_static_s``).
    margin_s
        Trimmed from each end of every static/rate segment.
    min_static_s
        Shortest accepted static/rate segment after trimming; a protocol's
        ``options.min_static_s`` overrides it when larger.
    threshold
        ``auto`` (initial rest where the protocol declares ``options.initial_rest_s``, else
        robust), ``robust``, ``initial_rest`` or ``fixed`` (``acc_threshold_g``/
        ``gyr_threshold_dps``).
    threshold_factor
        Threshold as a multiple of the estimated noise floor of the moving variance.
    acc_threshold_g, gyr_threshold_dps
        ``fixed`` mode: moving standard deviation thresholds (g, deg/s; triad root-sum-square).
    acc_floor_g, gyr_floor_dps
        Smallest threshold (moving standard deviation) whatever the data.
    min_rate_dps
        A quiet gyro run turning faster than this (about the rest level) is a rate plateau; a
        window-mean rate above it is turning (rotation spans).
    min_rate_noise_factor
        The same turning threshold when the gyro's scale is unknown (no sensor model, raw unit
        not deg/s or rad/s): this many times the per-axis standard deviation of the gyro at
        rest (module docstring, step 1).
    rate_rel_tol
        Allowed moving standard deviation of a plateau as a fraction of its rate.
    moving_factor
        A segment whose own variance exceeds this multiple of the threshold is ``moving``.
    gravity_tol_deg
        Largest angle between commanded gravity and the mean acceleration direction: nominal in
        the first matching pass (mount errors, misalignment and nominal-offset errors included),
        then corrected per axis from the matched poses (module docstring, step 7).
    rate_tol_dps, rate_tol_rel
        Largest rate error ``rate_tol_dps + rate_tol_rel * |commanded|`` for rate matching.
    angle_tol_deg, angle_tol_rel
        Largest integrated-angle error ``angle_tol_deg + angle_tol_rel * |commanded|``.
    n_eff_method
        Effective sample count estimator (``ips`` or ``ar1``, :mod:`strapcal.segment.stats`).
    """

    window_s: float = 0.25
    margin_s: float = 0.1
    min_static_s: float = 0.5
    threshold: ThresholdMode = "auto"
    threshold_factor: float = 4.0
    acc_threshold_g: float | None = None
    gyr_threshold_dps: float | None = None
    acc_floor_g: float = 2e-4
    gyr_floor_dps: float = 0.02
    min_rate_dps: float = 3.0
    min_rate_noise_factor: float = 20.0
    rate_rel_tol: float = 0.01
    moving_factor: float = 4.0
    gravity_tol_deg: float = 25.0
    rate_tol_dps: float = 10.0
    rate_tol_rel: float = 0.1
    angle_tol_deg: float = 30.0
    angle_tol_rel: float = 0.1
    n_eff_method: NEffMethod = "ips"

    def __post_init__(self) -> None:
        positive = (
            "window_s",
            "min_static_s",
            "threshold_factor",
            "acc_floor_g",
            "gyr_floor_dps",
            "min_rate_dps",
            "min_rate_noise_factor",
            "moving_factor",
            "gravity_tol_deg",
            "rate_tol_dps",
            "angle_tol_deg",
        )
        for name in positive:
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
                raise ConfigError(
                    f"segment params: {name} must be a positive number, got {value!r}"
                )
        for name in ("margin_s", "rate_rel_tol", "rate_tol_rel", "angle_tol_rel"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
                raise ConfigError(f"segment params: {name} must be >= 0, got {value!r}")
        if self.threshold not in ("auto", "robust", "initial_rest", "fixed"):
            raise ConfigError(
                f"segment params: threshold must be auto, robust, initial_rest or fixed, "
                f"got {self.threshold!r}"
            )
        if self.threshold == "fixed":
            for name in ("acc_threshold_g", "gyr_threshold_dps"):
                value = getattr(self, name)
                if value is None or not math.isfinite(value) or value <= 0:
                    raise ConfigError(
                        f"segment params: threshold 'fixed' needs a positive {name}, got {value!r}"
                    )
        if self.n_eff_method not in ("ips", "ar1"):
            raise ConfigError(
                f"segment params: n_eff_method must be 'ips' or 'ar1', got {self.n_eff_method!r}"
            )

    @classmethod
    def for_protocol(cls, protocol: Protocol, **overrides: Any) -> SegmentParams:
        """Settings scaled to ``protocol``'s shortest still or rate step (one rule).

        Each of ``window_s``, ``margin_s`` and ``min_static_s`` is its default, but at most the
        fraction :data:`PROTOCOL_SCALING` (window 1/5, margin 1/10, minimum 0.3) of the shortest
        ``static``/``rate`` step's nominal duration: the defaults hold for steps of 1.25 s and
        more, and the reference paper's 1 s poses get a 0.2 s window, 0.1 s margins and a 0.3 s
        minimum. A field given in ``overrides`` is used as given (not scaled); every other field
        is its default. A protocol with no still or rate step gets the defaults.

        Examples
        --------
        >>> from strapcal import protocols
        >>> p = SegmentParams.for_protocol(protocols.get("eighteen_position"))
        >>> round(p.window_s, 6), round(p.margin_s, 6), round(p.min_static_s, 6)
        (0.2, 0.1, 0.3)
        >>> SegmentParams.for_protocol(protocols.get("handheld")) == SegmentParams()
        True
        """
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise ConfigError(
                f"segment params: unknown field {unknown[0]!r}; valid: {', '.join(sorted(names))}"
            )
        durations = [st.duration_s for st in protocol.steps if st.kind in ("static", "rate")]
        values: dict[str, Any] = {}
        if durations:
            shortest = min(durations)
            for name, fraction in PROTOCOL_SCALING.items():
                if name not in overrides:
                    default = next(f.default for f in fields(cls) if f.name == name)
                    values[name] = min(float(default), fraction * shortest)  # type: ignore[arg-type]
        values.update(overrides)
        return cls(**values)


@dataclass(frozen=True)
class SegmentResult:
    """Output of :func:`detect_segments`.

    Attributes
    ----------
    segments
        One row per segment, columns :data:`SEGMENT_COLUMNS`, sorted by start.
    acc_threshold_g, gyr_threshold_dps
        Thresholds used, as moving standard deviations (triad root-sum-square). The gyro's is in
        raw units (about the rest level) when ``gyr_conversion`` is ``data``.
    threshold_source
        ``initial_rest``, ``robust`` or ``fixed``; ``+held`` appended where a free hand-held
        session's held poses raised the gyro threshold (module docstring, step 3).
    acc_scale, acc_offset
        Accelerometer conversion used, per axis (raw per g; raw at 0 g).
    gyr_scale, gyr_offset
        Gyro conversion used, per axis (raw per deg/s, ``None`` when unknown; raw at rest).
    acc_conversion, gyr_conversion
        Where each conversion came from: ``sensor_model``, ``raw_unit`` (a physical raw unit
        with no sensor model: offset 0) or ``data`` (derived from the recording, module
        docstring, step 1: the accelerometer's centre and radius from its still means, the
        gyro's offset from its rest level and no scale).
    gyr_min_rate
        Turning threshold used (deg/s; raw units when ``gyr_conversion`` is ``data``).
    gyr_rest_dps
        Rest level of the converted gyro (per axis), removed before rate matching.
    """

    segments: pl.DataFrame
    acc_threshold_g: float
    gyr_threshold_dps: float
    threshold_source: str
    acc_scale: tuple[float, float, float]
    acc_offset: tuple[float, float, float]
    gyr_scale: tuple[float, float, float] | None
    gyr_offset: tuple[float, float, float]
    gyr_rest_dps: tuple[float, float, float]
    acc_conversion: str = "sensor_model"
    gyr_conversion: str = "sensor_model"
    gyr_min_rate: float = 3.0


def robust_floor(
    v: Array, *, start_quantile: float = 0.05, clip: float = 3.0, max_iter: int = 100
) -> float:
    """Noise floor of a moving-variance series: the median of its lowest populated cluster.

    Starting from a low quantile ``f`` of ``v`` (inside the rest cluster whenever at least that
    fraction of the recording is still), ``f <- median(v[v <= clip * f])`` is iterated to a fixed
    point. The result depends only on the distribution of ``v``, not on the number of samples.

    Examples
    --------
    >>> v = np.r_[np.full(300, 1.0), np.full(700, 100.0)]
    >>> robust_floor(v)
    1.0
    """
    x = np.asarray(v, dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return 0.0
    f = float(np.quantile(x, start_quantile))
    for _ in range(max_iter):
        kept = x[x <= clip * f]
        if kept.size == 0:
            break
        g = float(np.median(kept))
        if abs(g - f) <= 1e-12 * max(abs(f), 1e-300):
            f = g
            break
        f = g
    return f


def _runs(mask: NDArray[np.bool_]) -> NDArray[np.int64]:
    """``(k, 2)`` start/stop (exclusive) of the True runs of ``mask``."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts = np.flatnonzero(d == 1)
    stops = np.flatnonzero(d == -1)
    return np.stack([starts, stops], axis=1).astype(np.int64)


@dataclass
class _Seg:
    kind: str
    i0: int
    i1: int
    reason: str | None = None
    run0: int = 0
    run1: int = 0
    angle: Array | None = None
    step: int | None = None
    label: str | None = None
    saturated: bool = False


@dataclass(frozen=True)
class _Conversion:
    """Conversion of one recording's raw channels to g and deg/s (module docstring, step 1)."""

    acc_offset: Array
    acc_scale: Array
    gyr_offset: Array
    gyr_scale: Array | None  # None: unknown, the gyro stays in raw units about its rest level
    acc_rails: tuple[float, float]
    gyr_rails: tuple[float, float]
    acc_source: str
    gyr_source: str


#: Smallest ratio of the least to the largest spread of the still means for a sphere fit.
_SPHERE_SPAN = 0.1
#: Largest rms distance of the still means from the fitted sphere, as a fraction of its radius.
_SPHERE_RMS = 0.1


def _three(value: Any) -> Array:
    """A per-axis copy of a conversion term given as one number or three."""
    return np.broadcast_to(np.asarray(value, dtype=np.float64), (3,)).copy()


def _fit_sphere(points: Array) -> tuple[Array, float] | None:
    """Centre and radius of the sphere through ``points`` (linear least squares), or ``None``
    when they do not span three dimensions or do not lie on a sphere."""
    if points.shape[0] < 4:
        return None
    d = points - points.mean(axis=0)
    sv = np.linalg.svd(d, compute_uv=False)
    if not sv[0] > 0 or sv[-1] < _SPHERE_SPAN * sv[0]:
        return None
    design = np.concatenate([2.0 * points, np.ones((points.shape[0], 1))], axis=1)
    sol, *_ = np.linalg.lstsq(design, np.sum(points * points, axis=1), rcond=None)
    centre = sol[:3]
    r2 = float(sol[3] + centre @ centre)
    if not math.isfinite(r2) or r2 <= 0:
        return None
    radius = math.sqrt(r2)
    resid = np.linalg.norm(points - centre, axis=1) - radius
    if float(np.sqrt(np.mean(resid * resid))) > _SPHERE_RMS * radius:
        return None
    return centre, radius


def _conversions(
    acc_raw: Array,
    gyr_raw: Array,
    *,
    sensor_model: SensorModel | None,
    acc_raw_unit: str,
    gyr_raw_unit: str,
    still: Callable[[], tuple[NDArray[np.bool_], NDArray[np.bool_], int]],
) -> _Conversion:
    """The conversion used for detection: the sensor model's, a physical raw unit's, or one
    derived from the data (module docstring, step 1). ``still()`` gives the bootstrap masks
    ``(acc quiet, both quiet, window)`` on the raw data, computed only when needed."""
    inf = (-math.inf, math.inf)
    if sensor_model is not None:
        for group, unit, conv in (
            ("acc", acc_raw_unit, sensor_model.acc),
            ("gyr", gyr_raw_unit, sensor_model.gyr),
        ):
            if unit != conv.raw_unit:
                raise InputError(
                    f"session declares {group} raw unit {unit!r} but sensor model "
                    f"{sensor_model.name!r} outputs {conv.raw_unit!r}; fix the session's raw units "
                    "or its sensor_model"
                )
        a, g = sensor_model.acc, sensor_model.gyr
        return _Conversion(
            _three(a.offsets),
            _three(a.scales),
            _three(g.offsets),
            _three(g.scales),
            (a.rail_low, a.rail_high),
            (g.rail_low, g.rail_high),
            "sensor_model",
            "sensor_model",
        )
    acc_units = {"m/s^2": G0, "g": 1.0}
    gyr_units = {"deg/s": 1.0, "rad/s": math.pi / 180.0}
    acc_off, gyr_off = np.zeros(3), np.zeros(3)
    acc_src = gyr_src = "raw_unit"
    acc_scale = np.full(3, acc_units.get(acc_raw_unit, 0.0))
    gyr_unit = gyr_units.get(gyr_raw_unit)
    gyr_scale = None if gyr_unit is None else np.full(3, gyr_unit)
    if acc_raw_unit not in acc_units or gyr_scale is None:
        quiet_a, quiet_both, window = still()
        if acc_raw_unit not in acc_units:
            means = np.array(
                [acc_raw[s:e].mean(axis=0) for s, e in _runs(quiet_a) if e - s >= window]
            ).reshape(-1, 3)
            sphere = _fit_sphere(means)
            if sphere is not None:
                acc_off, acc_scale = sphere[0], np.full(3, sphere[1])
                acc_src = "data"
            else:  # too few distinct still poses for a centre: offset 0, median |acc| is 1 g
                norm = float(np.median(np.sqrt(np.sum(acc_raw * acc_raw, axis=1))))
                acc_scale = np.full(3, norm)
                acc_src = "data_norm"
                if not math.isfinite(norm) or norm <= 0:
                    raise InputError(
                        f"accelerometer data in {acc_raw_unit!r} with no sensor model: too few "
                        "distinct still poses to find its centre and the median |acc| is zero; "
                        "declare the session's sensor_model"
                    )
        if gyr_scale is None:
            sub = quiet_both if np.any(quiet_both) else quiet_a
            gyr_off = np.median(gyr_raw[sub] if np.any(sub) else gyr_raw, axis=0)
            gyr_src = "data"
    return _Conversion(acc_off, acc_scale, gyr_off, gyr_scale, inf, inf, acc_src, gyr_src)


def _quantum(x: Array) -> float:
    """Smallest step between distinct values of any column of ``x`` (0 when constant)."""
    steps = [np.diff(np.unique(col)) for col in x.T]
    pos = [float(st[st > 0].min()) for st in steps if np.any(st > 0)]
    return min(pos) if pos else 0.0


def _floors(
    va: Array, vg: Array, *, mode: str, rest_s: Any, protocol: Protocol, fs: float, window: int
) -> tuple[float, float]:
    """Noise floors of the summed moving variances (module docstring, step 3)."""
    n = va.shape[0]
    if mode == "initial_rest":
        if not isinstance(rest_s, int | float) or rest_s <= 0:
            raise ConfigError(
                f"segment params: threshold 'initial_rest' but protocol {protocol.name!r} "
                "declares no options.initial_rest_s; use threshold 'auto' or 'robust'"
            )
        stop = min(n, int(round(float(rest_s) * fs)) - window // 2)
        lo = window // 2
        if stop - lo < window:
            raise InputError(
                f"protocol {protocol.name!r}: initial rest of {rest_s} s is shorter than "
                "two detection windows; use threshold 'robust'"
            )
        return float(np.median(va[lo:stop])), float(np.median(vg[lo:stop]))
    stride = max(1, window // 4)  # the moving variance is smooth over a window
    return robust_floor(va[::stride]), robust_floor(vg[::stride])


def _check_samples(samples: pl.DataFrame, sample_rate_hz: float, window: int) -> None:
    missing = [c for c in ("t", *ACC, *GYR) if c not in samples.columns]
    if missing:
        raise InputError(f"samples: missing columns {missing}; the SAMPLES contract requires them")
    if not math.isfinite(sample_rate_hz) or sample_rate_hz <= 0:
        raise InputError(f"sessions.sample_rate_hz must be positive, got {sample_rate_hz!r}")
    n = samples.height
    if n < 2 * window:
        raise InputError(
            f"samples: only {n} samples, fewer than two detection windows ({2 * window}); "
            "record longer or lower window_s"
        )
    t = samples["t"].to_numpy()
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise InputError("samples.t must be finite and strictly increasing")
    for c in (*ACC, *GYR):
        col = samples[c]
        if col.null_count() or not np.all(np.isfinite(col.to_numpy())):
            raise InputError(f"samples.{c} has null or non-finite values; drop or repair them")


def _score_matrix(
    segs: list[_Seg],
    steps: tuple[Step, ...],
    *,
    acc: Array,
    gyr: Array,
    rest: Array,
    params: SegmentParams,
    gyr_known: bool,
) -> Array:
    """Pair scores (see :mod:`strapcal.segment.match`), ``-inf`` where incompatible.

    Quality ``q = 1 - (err / tol)^2`` with ``err`` the angle between commanded gravity and the
    nominal mean acceleration (static), the rate vector error after removing the rest level
    (rate) or the integrated angle vector error (rotation); unknown commands give ``q = 1``.
    Without a gyro scale (``gyr_known`` false) no commanded rate can be checked (rate plateaus
    match nothing) and every rotation is compatible with every rotation step.
    """
    n, m = len(segs), len(steps)
    kind = np.array([c.kind for c in segs])
    mean_a = np.zeros((n, 3))
    mean_w = np.zeros((n, 3))
    angle = np.zeros((n, 3))
    for i, c in enumerate(segs):
        if c.kind == "rotation":
            angle[i] = c.angle if c.angle is not None else 0.0
        else:
            mean_a[i] = acc[c.i0 : c.i1].mean(axis=0)
            mean_w[i] = gyr[c.i0 : c.i1].mean(axis=0) - rest
    norm_a = np.linalg.norm(mean_a, axis=1, keepdims=True)
    acc_dir = mean_a / np.where(norm_a > 0, norm_a, 1.0)
    st_kind = np.array([st.kind for st in steps])
    rate_dps = np.array([float(st.rate_dps or 0.0) for st in steps])
    axis = np.array(
        [st.rate_axis if st.rate_axis is not None else (0.0, 0.0, 1.0) for st in steps], dtype=float
    )
    gravity = np.array(
        [st.gravity if st.gravity is not None else (np.nan,) * 3 for st in steps], dtype=float
    )
    still_step = (st_kind == "static") | (
        (st_kind == "rate") & (np.abs(rate_dps) < params.min_rate_dps)
    )
    if not gyr_known:
        rate_dps = np.where(still_step, 0.0, np.nan)  # a commanded rate cannot be checked
    q = np.full((n, m), -np.inf)
    # static segments vs still steps: angle between gravity and the mean acceleration
    cosang = np.clip(acc_dir @ np.nan_to_num(gravity).T, -1.0, 1.0)
    err = np.degrees(np.arccos(cosang))
    q_static = np.where(
        np.isnan(gravity[:, 0])[None, :], 1.0, 1.0 - (err / params.gravity_tol_deg) ** 2
    )
    ok = (kind == "static")[:, None] & still_step[None, :] & (q_static > 0)
    q = np.where(ok, q_static, q)
    # rate plateaus vs moving rate steps: rate vector error
    cmd_w = axis * rate_dps[:, None]
    err_w = np.linalg.norm(mean_w[:, None, :] - cmd_w[None, :, :], axis=2)
    tol_w = params.rate_tol_dps + params.rate_tol_rel * np.abs(rate_dps)
    q_rate = 1.0 - (err_w / tol_w[None, :]) ** 2
    ok = (kind == "rate")[:, None] & ((st_kind == "rate") & ~still_step)[None, :] & (q_rate > 0)
    q = np.where(ok, q_rate, q)
    # rotations vs rotation steps: integrated angle vector error
    known = np.array(
        [gyr_known and st.angle_deg is not None and st.rate_axis is not None for st in steps],
        dtype=bool,
    )
    ang_deg = np.array([float(st.angle_deg or 0.0) for st in steps])
    cmd_a = axis * ang_deg[:, None]
    err_r = np.linalg.norm(angle[:, None, :] - cmd_a[None, :, :], axis=2)
    tol_r = params.angle_tol_deg + params.angle_tol_rel * np.abs(ang_deg)
    q_rot = np.where(known[None, :], 1.0 - (err_r / tol_r[None, :]) ** 2, 1.0)
    ok = (kind == "rotation")[:, None] & (st_kind == "rotation")[None, :] & (q_rot > 0)
    q = np.where(ok, q_rot, q)
    longest = max((c.i1 - c.i0 for c in segs), default=1)
    bonus = np.array([0.1 * (c.i1 - c.i0) / max(longest, 1) for c in segs])
    penalty = np.array([_UNUSABLE_PENALTY if c.reason is not None else 0.0 for c in segs])
    return MATCH_WEIGHT + q + (bonus - penalty)[:, None]


def _match_correction(
    segs: list[_Seg], pairs: list[tuple[int, int]], steps: tuple[Step, ...], *, acc: Array
) -> tuple[Array, Array] | None:
    """Per-axis ``(offset, scale)`` with ``acc ~ offset + scale * g_cmd`` from the matched poses.

    Least squares over the matched, usable static segments with a commanded gravity, per axis
    where at least :data:`_REFINE_MIN_POSES` of them span :data:`_REFINE_SPAN` of commanded
    component; other axes (and implausible fits: scale outside 0.5..2, offset beyond 1 g) keep
    the nominal ``(0, 1)``. ``None`` when no axis can be corrected.
    """
    means: list[Array] = []
    cmds: list[Array] = []
    for i, k in pairs:
        c, g = segs[i], steps[k].gravity
        if c.kind != "static" or c.reason is not None or g is None:
            continue
        gv = np.asarray(g, dtype=np.float64)
        nrm = float(np.linalg.norm(gv))
        if nrm <= 0:
            continue
        means.append(acc[c.i0 : c.i1].mean(axis=0))
        cmds.append(gv / nrm)
    if len(means) < _REFINE_MIN_POSES:
        return None
    m, g_cmd = np.array(means), np.array(cmds)
    offset, scale = np.zeros(3), np.ones(3)
    changed = False
    for ax in range(3):
        x = g_cmd[:, ax]
        if float(x.max() - x.min()) < _REFINE_SPAN:
            continue
        design = np.stack([np.ones_like(x), x], axis=1)
        (c0, k0), *_ = np.linalg.lstsq(design, m[:, ax], rcond=None)
        if 0.5 < k0 < 2.0 and abs(c0) < 1.0:
            offset[ax], scale[ax] = c0, k0
            changed = True
    return (offset, scale) if changed else None


def detect_segments(
    samples: pl.DataFrame,
    *,
    protocol: Protocol,
    sample_rate_hz: float,
    sensor_model: SensorModel | None,
    acc_raw_unit: str,
    gyr_raw_unit: str,
    params: SegmentParams,
) -> SegmentResult:
    """Detect, match and summarise the segments of one session.

    Parameters
    ----------
    samples
        The session's SAMPLES rows (``t``, ``acc_*``, ``gyr_*``; ``temp_c``, ``unit`` and
        ``session`` used where present), sorted by ``t``.
    protocol
        The session's commanded schedule.
    sample_rate_hz
        Nominal sample rate (windows and margins are converted with it).
    sensor_model
        Nominal conversions and rails; ``None`` derives the scale from the data.
    acc_raw_unit, gyr_raw_unit
        Raw units declared by the session (checked against ``sensor_model``).
    params
        Detection settings.

    Returns
    -------
    SegmentResult
        Segment rows (SEGMENTS contract plus the extra columns of the module docstring) and
        the thresholds used.

    Raises
    ------
    InputError
        Missing columns, non-finite values, non-increasing time, too few samples, or raw units
        that contradict the sensor model.
    """
    fs = float(sample_rate_hz)
    window = max(3, int(round(params.window_s * fs))) if math.isfinite(fs) and fs > 0 else 3
    _check_samples(samples, fs, window)
    n = samples.height
    t = samples["t"].to_numpy().astype(np.float64)
    acc_raw = samples.select(ACC).to_numpy().astype(np.float64)
    gyr_raw = samples.select(GYR).to_numpy().astype(np.float64)
    mode: str = params.threshold
    rest_s = protocol.options.get("initial_rest_s")
    if mode == "auto":
        mode = "initial_rest" if isinstance(rest_s, int | float) and rest_s > 0 else "robust"
    free = protocol.free_poses

    def still_raw() -> tuple[NDArray[np.bool_], NDArray[np.bool_], int]:
        # the thresholds below, on the raw data: moving variances are offset-free and their
        # ratio to the noise floor does not depend on the scale
        _, v_raw = moving_mean_var(np.concatenate([acc_raw, gyr_raw], axis=1), window=window)
        va_r, vg_r = v_raw[:, :3].sum(axis=1), v_raw[:, 3:].sum(axis=1)
        fa, fg = _floors(
            va_r,
            vg_r,
            mode="robust" if mode == "fixed" else mode,
            rest_s=rest_s,
            protocol=protocol,
            fs=fs,
            window=window,
        )
        qa = va_r <= fa * params.threshold_factor
        return qa, qa & (vg_r <= fg * params.threshold_factor), window

    conv = _conversions(
        acc_raw,
        gyr_raw,
        sensor_model=sensor_model,
        acc_raw_unit=acc_raw_unit,
        gyr_raw_unit=gyr_raw_unit,
        still=still_raw,
    )
    gyr_known = conv.gyr_scale is not None
    acc = (acc_raw - conv.acc_offset) / conv.acc_scale  # g
    gyr_scale = conv.gyr_scale if conv.gyr_scale is not None else np.ones(3)
    gyr = (gyr_raw - conv.gyr_offset) / gyr_scale  # deg/s (raw units when unknown)

    m6, v6 = moving_mean_var(np.concatenate([acc, gyr], axis=1), window=window)
    mg = m6[:, 3:]
    va = v6[:, :3].sum(axis=1)
    vg = v6[:, 3:].sum(axis=1)

    # --- thresholds (variance of the moving window, summed over a triad) ---
    # with no gyro scale the smallest gyro threshold is half its quantisation step
    gyr_floor = params.gyr_floor_dps if gyr_known else 0.5 * _quantum(gyr_raw)
    if mode == "fixed":
        thr_a = float(params.acc_threshold_g or 0.0) ** 2
        thr_g = float(params.gyr_threshold_dps or 0.0) ** 2
        floor_g = thr_g / params.threshold_factor
    else:
        floor_a, floor_g = _floors(
            va, vg, mode=mode, rest_s=rest_s, protocol=protocol, fs=fs, window=window
        )
        thr_a = max(floor_a * params.threshold_factor, params.acc_floor_g**2)
        thr_g = max(floor_g * params.threshold_factor, gyr_floor**2)
    min_rate = (
        params.min_rate_dps
        if gyr_known
        else params.min_rate_noise_factor * max(math.sqrt(floor_g / 3.0), gyr_floor)
    )

    quiet_a = va <= thr_a
    source = mode
    min_static_s = params.min_static_s
    opt_min = protocol.options.get("min_static_s")
    if isinstance(opt_min, int | float) and opt_min > min_static_s:
        min_static_s = float(opt_min)
    margin = int(round(params.margin_s * fs))
    min_len = max(2, int(math.ceil(min_static_s * fs)))
    if free and mode != "fixed":
        # poses held by hand: the tremor, not the sensor noise, sets the gyro's still level;
        # it is the median gyro variance while the accelerometer is still after the initial rest
        rest_runs = [
            (s0, e0) for s0, e0 in _runs(quiet_a & (vg <= thr_g)) if e0 - s0 >= min_len + 2 * margin
        ]
        after = quiet_a.copy()
        after[: rest_runs[0][1] if rest_runs else 0] = False
        if np.any(after):
            held = float(np.median(vg[after]))
            if held * params.threshold_factor > thr_g:
                thr_g = held * params.threshold_factor
                source = f"{mode}+held"

    quiet_both = quiet_a & (vg <= thr_g)
    sub = quiet_both[:: max(1, window // 4)]
    rest = np.median(gyr[:: max(1, window // 4)][sub], axis=0) if np.any(sub) else np.zeros(3)
    rate_mag = np.sqrt(np.sum((mg - rest) ** 2, axis=1))
    quiet_g = vg <= thr_g + (params.rate_rel_tol * rate_mag) ** 2

    # --- candidate plateaus ---
    has_rate_steps = any(st.kind == "rate" for st in protocol.steps)
    cands: list[_Seg] = []
    for s, e in _runs(quiet_g):
        if e - s < window:
            continue
        w_run = gyr[s:e].mean(axis=0) - rest
        if float(np.linalg.norm(w_run)) > min_rate:
            if has_rate_steps:  # otherwise a steady turn, part of a rotation
                cands.append(_Seg("rate", int(s), int(e)))
            continue
        for s2, e2 in _runs(quiet_a[s:e]):
            if e2 - s2 >= window:
                cands.append(_Seg("static", int(s + s2), int(s + e2)))
    for c in cands:
        c.run0, c.run1 = c.i0, c.i1
        i0, i1 = c.i0 + margin, c.i1 - margin
        if i1 - i0 < min_len:
            c.reason = "too_short"
            if i1 > i0:
                c.i0, c.i1 = i0, i1
        else:
            c.i0, c.i1 = i0, i1

    # --- rotations: the motion between still segments (or a still and the recording's edge) ---
    anchors = [c for c in cands if c.reason is None and (c.kind == "static" or has_rate_steps)]
    turning = rate_mag > min_rate  # smoothed (window-mean) rate off the rest level
    rots: list[_Seg] = []
    bounds: list[tuple[_Seg | None, _Seg | None]] = list(
        zip([None, *anchors], [*anchors, None], strict=True)
    )
    for a, b in bounds:
        if (a is not None and a.kind != "static") or (b is not None and b.kind != "static"):
            continue
        if a is None and b is None:
            continue
        r0 = a.run1 if a is not None else 0
        r1 = b.run0 if b is not None else n
        if r1 - r0 < 2:
            continue
        ref = [c for c in (a, b) if c is not None]
        bias = np.mean([gyr[c.i0 : c.i1].mean(axis=0) for c in ref], axis=0)

        def integrate(s0: int, s1: int, bias: Array = bias) -> Array:
            lo, hi = max(s0 - 1, 0), min(s1 + 1, n)
            wv = gyr[lo:hi] - bias
            dt = np.diff(t[lo:hi])
            return np.sum(0.5 * (wv[1:] + wv[:-1]) * dt[:, None], axis=0)  # trapezoid, deg

        merged: list[tuple[int, int, Array]] = []
        if free and a is not None and b is not None:
            merged = [(r0, r1, integrate(r0, r1))]  # a free motion from one pose to the next
        else:
            spans = [
                (int(r0 + s0), int(r0 + s1))
                for s0, s1 in _runs(turning[r0:r1])
                if s1 - s0 >= window // 2
            ]
            # strokes of one turn (a re-grip pause) share the turning axis: merge them; a change
            # of axis starts a new motion
            for s0, s1 in spans:
                ang = integrate(s0, s1)
                if merged:
                    p0, _, pang = merged[-1]
                    den = float(np.linalg.norm(pang) * np.linalg.norm(ang))
                    if den > 0 and float(pang @ ang) / den > 0.8:
                        merged[-1] = (p0, s1, integrate(p0, s1))
                        continue
                merged.append((s0, s1, ang))
            if a is not None and b is not None and len(merged) <= 1:
                merged = [(r0, r1, integrate(r0, r1))]  # one turn between stills: all of it
        for s0, s1, ang in merged:
            rot = _Seg("rotation", s0, s1, angle=ang)
            rot.run0, rot.run1 = s0, s1
            rots.append(rot)
    segs = sorted(cands + rots, key=lambda c: (c.i0, c.i1))

    # --- saturation (declared rails only) and creep ---
    a_lo, a_hi = conv.acc_rails
    g_lo, g_hi = conv.gyr_rails
    for c in segs:
        ar, gr = acc_raw[c.i0 : c.i1], gyr_raw[c.i0 : c.i1]
        c.saturated = bool(
            np.any(ar <= a_lo) or np.any(ar >= a_hi) or np.any(gr <= g_lo) or np.any(gr >= g_hi)
        )
        if c.reason is not None:
            continue
        if c.saturated:
            c.reason = "saturated"
            continue
        if c.kind == "static":
            var_a = float(acc[c.i0 : c.i1].var(axis=0).sum())
            var_g = float(gyr[c.i0 : c.i1].var(axis=0).sum())
            if var_a > params.moving_factor * thr_a or var_g > params.moving_factor * thr_g:
                c.reason = "moving"
        elif c.kind == "rate":
            seg_g = gyr[c.i0 : c.i1]
            w = float(np.linalg.norm(seg_g.mean(axis=0) - rest))
            allowed = thr_g + (params.rate_rel_tol * w) ** 2
            if float(seg_g.var(axis=0).sum()) > params.moving_factor * allowed:
                c.reason = "moving"

    # --- matching ---
    steps = protocol.steps
    if free:
        _match_free(segs, steps)
    else:
        _match_schedule(
            segs,
            steps,
            acc=acc,
            gyr=gyr,
            rest=rest,
            params=params,
            gyr_known=gyr_known,
        )

    frame = _frame(
        segs,
        samples=samples,
        t=t,
        acc_raw=acc_raw,
        gyr_raw=gyr_raw,
        steps=steps,
        method=params.n_eff_method,
        angles=gyr_known,
    )

    def vec(x: Array) -> tuple[float, float, float]:
        return (float(x[0]), float(x[1]), float(x[2]))

    return SegmentResult(
        segments=frame,
        acc_threshold_g=math.sqrt(thr_a),
        gyr_threshold_dps=math.sqrt(thr_g),
        threshold_source=source,
        acc_scale=vec(conv.acc_scale),
        acc_offset=vec(conv.acc_offset),
        gyr_scale=None if conv.gyr_scale is None else vec(conv.gyr_scale),
        gyr_offset=vec(conv.gyr_offset),
        gyr_rest_dps=vec(rest),
        acc_conversion=conv.acc_source,
        gyr_conversion=conv.gyr_source,
        gyr_min_rate=min_rate,
    )


def _match_schedule(
    segs: list[_Seg],
    steps: tuple[Step, ...],
    *,
    acc: Array,
    gyr: Array,
    rest: Array,
    params: SegmentParams,
    gyr_known: bool,
) -> None:
    """Align the segments to a fixed schedule (step 7); sets ``step``, ``label``, ``reason``."""
    order = [c for c in segs if c.reason != "too_short"]
    if not (order and steps):
        for c in order:
            if c.reason is None:
                c.reason = "unmatched"
        return

    def scores(a: Array) -> Array:
        return _score_matrix(
            order,
            steps,
            acc=a,
            gyr=gyr,
            rest=rest,
            params=params,
            gyr_known=gyr_known,
        )

    score = scores(acc)
    pairs = align(score)
    # step 7: match again with the acceleration corrected per axis from the matched poses
    for _ in range(_REFINE_PASSES):
        corr = _match_correction(order, pairs, steps, acc=acc)
        if corr is None:
            break
        score = scores((acc - corr[0]) / corr[1])
        new_pairs = align(score)
        if new_pairs == pairs:
            break
        pairs = new_pairs
    for i, k in pairs:
        order[i].step = k
        order[i].label = steps[k].label or None
    matched_idx = [i for i, _ in pairs]
    for i, c in enumerate(order):
        if c.step is not None or c.reason is not None:
            continue
        before = [j for j in matched_idx if j < i]
        after = [j for j in matched_idx if j > i]
        near = ([before[-1]] if before else []) + ([after[0]] if after else [])
        dup = any(
            order[j].step is not None and np.isfinite(score[i, order[j].step or 0]) for j in near
        )
        c.reason = "duplicate" if dup else "unmatched"


def _match_free(segs: list[_Seg], steps: tuple[Step, ...]) -> None:
    """Match a free hand-held session (module docstring, step 7): the first usable static
    segment is the initial rest, every later one pose ``k``, the motion between two consecutive
    ones rotation ``k``; nothing is a duplicate."""
    still = [k for k, st in enumerate(steps) if st.kind == "static"]
    moves = [k for k, st in enumerate(steps) if st.kind == "rotation"]
    poses = [c for c in segs if c.kind == "static" and c.reason is None]
    ends = {c.run1: j for j, c in enumerate(poses)}
    starts = {c.run0: j for j, c in enumerate(poses)}
    for j, c in enumerate(poses):
        c.step = still[min(j, len(still) - 1)]
        c.label = (steps[0].label or "initial rest") if j == 0 else f"pose {j}"
    for c in segs:
        if c.kind != "rotation":
            if c.reason is None and c.step is None:
                c.reason = "unmatched"
            continue
        j0, j1 = ends.get(c.run0), starts.get(c.run1)
        if j0 is not None and j1 == j0 + 1:
            c.step = moves[min(j0, len(moves) - 1)]
            c.label = f"move {j1}"
        elif c.reason is None:
            c.reason = "unmatched"


def _first(samples: pl.DataFrame, col: str) -> str:
    if col in samples.columns and samples.height:
        value = samples[col][0]
        return "" if value is None else str(value)
    return ""


def _frame(
    segs: list[_Seg],
    *,
    samples: pl.DataFrame,
    t: Array,
    acc_raw: Array,
    gyr_raw: Array,
    steps: tuple[Step, ...],
    method: NEffMethod,
    angles: bool = True,
) -> pl.DataFrame:
    unit, session = _first(samples, "unit"), _first(samples, "session")
    temp = (
        samples["temp_c"].cast(pl.Float64).to_numpy()
        if "temp_c" in samples.columns
        else np.full(samples.height, np.nan)
    )
    temp = np.where(np.isfinite(temp), temp, np.nan) if temp.dtype.kind == "f" else temp
    rows: dict[str, list[Any]] = {c: [] for c in SEGMENT_COLUMNS}
    n = samples.height
    for sid, c in enumerate(segs):
        i0, i1 = c.i0, c.i1
        raw = np.concatenate([acc_raw[i0:i1], gyr_raw[i0:i1]], axis=1)
        rows["unit"].append(unit)
        rows["session"].append(session)
        rows["segment_id"].append(sid)
        rows["kind"].append(c.kind)
        rows["t_start"].append(float(t[i0]))
        rows["t_end"].append(float(t[i1 - 1]) if i1 <= n else float(t[-1]))
        rows["i_start"].append(i0)
        rows["i_end"].append(i1)
        rows["n"].append(i1 - i0)
        means = raw.mean(axis=0)
        stds = raw.std(axis=0, ddof=1) if i1 - i0 > 1 else np.zeros(6)
        for j, ch in enumerate((*ACC, *GYR)):
            rows[f"mean_{ch}"].append(float(means[j]))
            rows[f"std_{ch}"].append(float(stds[j]))
        if c.kind == "rotation":
            rows["n_eff_acc"].append(None)
            rows["n_eff_gyr"].append(None)
        else:
            cnt = i1 - i0
            tau = cnt / effective_sample_sizes(raw, method=method)  # per channel
            rows["n_eff_acc"].append(float(cnt / tau[:3].mean()))
            rows["n_eff_gyr"].append(float(cnt / tau[3:].mean()))
        seg_t = temp[i0:i1]
        seg_t = seg_t[np.isfinite(seg_t)]
        rows["temp_c"].append(float(seg_t.mean()) if seg_t.size else None)
        st = steps[c.step] if c.step is not None else None
        rows["step"].append(c.step)
        g = st.gravity if st is not None else None
        for j, a in enumerate(AXES):
            rows[f"cmd_g{a}"].append(float(g[j]) if g is not None else None)
        w: list[float | None] = [None, None, None]
        if st is not None and st.kind == "rate":
            axis = st.rate_axis if st.rate_axis is not None else (0.0, 0.0, 1.0)
            w = [float(axis[j]) * float(st.rate_dps or 0.0) for j in range(3)]
        for j, a in enumerate(AXES):
            rows[f"cmd_w{a}"].append(w[j])
        rows["cmd_angle_deg"].append(
            float(st.angle_deg) if st is not None and st.angle_deg is not None else None
        )
        rows["saturated"].append(c.saturated)
        rows["rejected"].append(c.reason)
        if c.angle is not None:
            dom = int(np.argmax(np.abs(c.angle)))
            for j, a in enumerate(AXES):  # no gyro scale: no angle in degrees
                rows[f"rot_angle_{a}_deg"].append(float(c.angle[j]) if angles else None)
            rows["rot_angle_deg"].append(float(c.angle[dom]) if angles else None)
            rows["rot_axis"].append(AXES[dom])
        else:
            for a in AXES:
                rows[f"rot_angle_{a}_deg"].append(None)
            rows["rot_angle_deg"].append(None)
            rows["rot_axis"].append(None)
        rows["label"].append(c.label)
    cols = list(SEGMENT_COLUMNS)
    return pl.DataFrame(
        list(zip(*(rows[c] for c in cols), strict=True)), schema=SEGMENT_COLUMNS, orient="row"
    )
