"""Segment detection: static poses, rate plateaus and rotations of one recording session.

Method
------
1. Raw channels are converted with the sensor model's nominal conversion
   (:mod:`strapcal.sensors`) to g and deg/s, so thresholds mean the same for duty cycle, volts,
   counts and SI data. Without a known sensor model the accelerometer scale is taken from the
   data (the median ``|acc|`` of the recording is 1 g, offset 0) and the gyro scale from its raw
   unit (``deg/s`` or ``rad/s``; any other unit is used as if it were deg/s).
2. The centred moving variance over ``window_s`` (summed over the three axes of a triad) is
   computed with cumulative sums (O(n), no loop over samples).
3. The noise floor of each triad's moving variance is estimated robustly and independently of the
   recording length: either from the initial rest period where the protocol declares one
   (``options.initial_rest_s``: median over that period), or by iterated clipping of the
   moving-variance distribution (from its 5 % quantile, ``f <- median(v[v <= 3 f])``, which settles
   on the lowest populated cluster, i.e. the rest noise; a quantile-type statistic, so a recording
   made longer with the same mix of still and moving time gives the same value). The threshold is
   ``threshold_factor`` times that floor (variance ratio), but never below
   ``acc_floor_g^2``/``gyr_floor_dps^2`` (noise-free or heavily quantised data).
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
   are strokes of one turn (a re-grip pause) and are merged. Rate plateaus are
   segments of their own only when the protocol has rate steps; otherwise a steady turn is part
   of a rotation.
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
   compatible with a step that another segment matched better).

A recording with no usable segment is not an error here: its rows (possibly none) carry the
reasons, and the fits downstream raise :class:`~strapcal.errors.FitError` naming what is missing.
Unusable *input* (missing columns, non-finite values, time not increasing, too few samples, raw
units contradicting the sensor model) raises :class:`~strapcal.errors.InputError`.

Output columns beyond the SEGMENTS contract: ``rot_angle_x_deg``, ``rot_angle_y_deg``,
``rot_angle_z_deg`` (integrated, bias-corrected gyro angle vector of a rotation, nominal deg),
``rot_angle_deg`` (its component about the dominant axis), ``rot_axis`` (``x``/``y``/``z``) and
``label`` (the matched step's label).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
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
        A quiet gyro run turning faster than this (about the rest level) is a rate plateau.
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


@dataclass(frozen=True)
class SegmentResult:
    """Output of :func:`detect_segments`.

    Attributes
    ----------
    segments
        One row per segment, columns :data:`SEGMENT_COLUMNS`, sorted by start.
    acc_threshold_g, gyr_threshold_dps
        Thresholds used, as moving standard deviations (triad root-sum-square).
    threshold_source
        ``initial_rest``, ``robust`` or ``fixed``.
    acc_scale, acc_offset
        Nominal accelerometer conversion used (raw per g, raw at 0 g).
    gyr_scale, gyr_offset
        Nominal gyro conversion used (raw per deg/s, raw at rest).
    gyr_rest_dps
        Rest level of the nominally converted gyro (per axis), removed before rate matching.
    """

    segments: pl.DataFrame
    acc_threshold_g: float
    gyr_threshold_dps: float
    threshold_source: str
    acc_scale: float
    acc_offset: float
    gyr_scale: float
    gyr_offset: float
    gyr_rest_dps: tuple[float, float, float]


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


def _conversions(
    acc_raw: Array,
    *,
    sensor_model: SensorModel | None,
    acc_raw_unit: str,
    gyr_raw_unit: str,
) -> tuple[float, float, float, float, tuple[float, float], tuple[float, float]]:
    """(acc offset, acc scale, gyr offset, gyr scale, acc rails, gyr rails)."""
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
        return (
            a.offset,
            a.scale,
            g.offset,
            g.scale,
            (a.rail_low, a.rail_high),
            (g.rail_low, g.rail_high),
        )
    if acc_raw_unit == "m/s^2":
        acc_scale = G0
    elif acc_raw_unit == "g":
        acc_scale = 1.0
    else:
        norm = np.sqrt(np.sum(acc_raw * acc_raw, axis=1))
        acc_scale = float(np.median(norm))
        if not math.isfinite(acc_scale) or acc_scale <= 0:
            raise InputError(
                f"accelerometer data in {acc_raw_unit!r} with no sensor model: the median |acc| "
                "is zero, so no scale can be derived; declare the session's sensor_model"
            )
    gyr_scale = math.pi / 180.0 if gyr_raw_unit == "rad/s" else 1.0
    inf = (-math.inf, math.inf)
    return 0.0, acc_scale, 0.0, gyr_scale, inf, inf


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
) -> Array:
    """Pair scores (see :mod:`strapcal.segment.match`), ``-inf`` where incompatible.

    Quality ``q = 1 - (err / tol)^2`` with ``err`` the angle between commanded gravity and the
    nominal mean acceleration (static), the rate vector error after removing the rest level
    (rate) or the integrated angle vector error (rotation); unknown commands give ``q = 1``.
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
        [st.angle_deg is not None and st.rate_axis is not None for st in steps], dtype=bool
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
    a_off, a_scale, g_off, g_scale, a_rails, g_rails = _conversions(
        acc_raw, sensor_model=sensor_model, acc_raw_unit=acc_raw_unit, gyr_raw_unit=gyr_raw_unit
    )
    acc = (acc_raw - a_off) / a_scale  # g
    gyr = (gyr_raw - g_off) / g_scale  # deg/s

    m6, v6 = moving_mean_var(np.concatenate([acc, gyr], axis=1), window=window)
    mg = m6[:, 3:]
    va = v6[:, :3].sum(axis=1)
    vg = v6[:, 3:].sum(axis=1)

    # --- thresholds (variance of the moving window, summed over a triad) ---
    mode: str = params.threshold
    rest_s = protocol.options.get("initial_rest_s")
    if mode == "auto":
        mode = "initial_rest" if isinstance(rest_s, int | float) and rest_s > 0 else "robust"
    if mode == "fixed":
        thr_a = float(params.acc_threshold_g or 0.0) ** 2
        thr_g = float(params.gyr_threshold_dps or 0.0) ** 2
    else:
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
            floor_a = float(np.median(va[lo:stop]))
            floor_g = float(np.median(vg[lo:stop]))
        else:
            stride = max(1, window // 4)  # the moving variance is smooth over a window
            floor_a = robust_floor(va[::stride])
            floor_g = robust_floor(vg[::stride])
        thr_a = max(floor_a * params.threshold_factor, params.acc_floor_g**2)
        thr_g = max(floor_g * params.threshold_factor, params.gyr_floor_dps**2)

    quiet_a = va <= thr_a
    quiet_both = quiet_a & (vg <= thr_g)
    sub = quiet_both[:: max(1, window // 4)]
    rest = np.median(gyr[:: max(1, window // 4)][sub], axis=0) if np.any(sub) else np.zeros(3)
    rate_mag = np.sqrt(np.sum((mg - rest) ** 2, axis=1))
    quiet_g = vg <= thr_g + (params.rate_rel_tol * rate_mag) ** 2

    # --- candidate plateaus ---
    min_static_s = params.min_static_s
    opt_min = protocol.options.get("min_static_s")
    if isinstance(opt_min, int | float) and opt_min > min_static_s:
        min_static_s = float(opt_min)
    margin = int(round(params.margin_s * fs))
    min_len = max(2, int(math.ceil(min_static_s * fs)))
    has_rate_steps = any(st.kind == "rate" for st in protocol.steps)
    cands: list[_Seg] = []
    for s, e in _runs(quiet_g):
        if e - s < window:
            continue
        w_run = gyr[s:e].mean(axis=0) - rest
        if float(np.linalg.norm(w_run)) > params.min_rate_dps:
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
    turning = rate_mag > params.min_rate_dps  # smoothed (window-mean) rate off the rest level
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
        spans = [
            (int(r0 + s0), int(r0 + s1))
            for s0, s1 in _runs(turning[r0:r1])
            if s1 - s0 >= window // 2
        ]
        ref = [c for c in (a, b) if c is not None]
        bias = np.mean([gyr[c.i0 : c.i1].mean(axis=0) for c in ref], axis=0)

        def integrate(s0: int, s1: int, bias: Array = bias) -> Array:
            lo, hi = max(s0 - 1, 0), min(s1 + 1, n)
            wv = gyr[lo:hi] - bias
            dt = np.diff(t[lo:hi])
            return np.sum(0.5 * (wv[1:] + wv[:-1]) * dt[:, None], axis=0)  # trapezoid, deg

        # strokes of one turn (a re-grip pause) share the turning axis: merge them; a change of
        # axis starts a new motion
        merged: list[tuple[int, int, Array]] = []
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
            merged = [(r0, r1, integrate(r0, r1))]  # one turn between stills: all of the motion
        for s0, s1, ang in merged:
            rot = _Seg("rotation", s0, s1, angle=ang)
            rot.run0, rot.run1 = s0, s1
            rots.append(rot)
    segs = sorted(cands + rots, key=lambda c: (c.i0, c.i1))

    # --- saturation and creep ---
    a_lo, a_hi = a_rails
    g_lo, g_hi = g_rails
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
    order = [c for c in segs if c.reason != "too_short"]
    steps = protocol.steps
    if order and steps:
        score = _score_matrix(order, steps, acc=acc, gyr=gyr, rest=rest, params=params)
        pairs = align(score)
        # step 7: match again with the acceleration corrected per axis from the matched poses
        for _ in range(_REFINE_PASSES):
            corr = _match_correction(order, pairs, steps, acc=acc)
            if corr is None:
                break
            acc_c = (acc - corr[0]) / corr[1]
            score = _score_matrix(order, steps, acc=acc_c, gyr=gyr, rest=rest, params=params)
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
                order[j].step is not None and np.isfinite(score[i, order[j].step or 0])
                for j in near
            )
            c.reason = "duplicate" if dup else "unmatched"
    else:
        for c in order:
            if c.reason is None:
                c.reason = "unmatched"

    frame = _frame(
        segs,
        samples=samples,
        t=t,
        acc_raw=acc_raw,
        gyr_raw=gyr_raw,
        steps=steps,
        method=params.n_eff_method,
    )
    return SegmentResult(
        segments=frame,
        acc_threshold_g=math.sqrt(thr_a),
        gyr_threshold_dps=math.sqrt(thr_g),
        threshold_source=mode,
        acc_scale=a_scale,
        acc_offset=a_off,
        gyr_scale=g_scale,
        gyr_offset=g_off,
        gyr_rest_dps=(float(rest[0]), float(rest[1]), float(rest[2])),
    )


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
            for j, a in enumerate(AXES):
                rows[f"rot_angle_{a}_deg"].append(float(c.angle[j]))
            dom = int(np.argmax(np.abs(c.angle)))
            rows["rot_angle_deg"].append(float(c.angle[dom]))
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
