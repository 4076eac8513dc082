"""Static detection and take quality for guided recording (pure: arrays in, verdicts out).

Live data are converted with the sensor model's nominal conversion (g, deg/s) and judged on a
moving window: the unit is *still* when the per-axis standard deviation of the accelerometer
(and gyro) over the last ``window_s`` is below the thresholds, and *in pose* when the mean
specific force points within ``pose_tol_deg`` of the step's commanded gravity direction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from strapcal.protocols.model import Step
from strapcal.sensors import get_sensor_model

__all__ = [
    "StaticCriteria",
    "TakeVerdict",
    "assess_take",
    "moving_std",
    "static_since",
    "to_nominal",
]


@dataclass(frozen=True)
class StaticCriteria:
    """Thresholds of the static detector and of take acceptance.

    ``window_s``: moving window; ``acc_std_g`` / ``gyr_std_dps``: largest per-axis moving
    standard deviation of a still unit; ``pose_tol_deg``: largest angle between the measured and
    the commanded gravity direction; ``max_drop_frac``: largest fraction of frames lost in a
    take; ``min_static_s``: how long the unit must be still before recording starts.
    """

    window_s: float = 0.2
    acc_std_g: float = 0.02
    gyr_std_dps: float = 1.0
    pose_tol_deg: float = 30.0
    max_drop_frac: float = 0.05
    min_static_s: float = 0.5


@dataclass(frozen=True)
class TakeVerdict:
    """Whether a take is usable; ``reason`` says why not (``""`` when ``ok``)."""

    ok: bool
    reason: str = ""


def to_nominal(
    values: NDArray[np.float64], *, sensor_model: str
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Raw (n, >=6) samples to nominal g (acc) and deg/s (gyr) with the sensor model."""
    model = get_sensor_model(sensor_model)
    acc = (values[:, 0:3] - model.acc.offset) / model.acc.scale
    gyr = (values[:, 3:6] - model.gyr.offset) / model.gyr.scale
    return acc, gyr


def moving_std(x: NDArray[np.float64], *, window: int) -> NDArray[np.float64]:
    """Per-column standard deviation over every full window of ``window`` rows (cumsum-based)."""
    n = x.shape[0]
    if window < 1 or n < window:
        return np.zeros((0, x.shape[1]))
    xc = x - x.mean(axis=0)
    c1 = np.vstack([np.zeros((1, x.shape[1])), np.cumsum(xc, axis=0)])
    c2 = np.vstack([np.zeros((1, x.shape[1])), np.cumsum(xc * xc, axis=0)])
    s1 = c1[window:] - c1[:-window]
    s2 = c2[window:] - c2[:-window]
    var = np.maximum(s2 / window - (s1 / window) ** 2, 0.0)
    return np.sqrt(var)


def _still(
    acc: NDArray[np.float64], gyr: NDArray[np.float64], *, window: int, criteria: StaticCriteria
) -> NDArray[np.bool_]:
    sa = moving_std(acc, window=window)
    sg = moving_std(gyr, window=window)
    return (sa.max(axis=1) <= criteria.acc_std_g) & (sg.max(axis=1) <= criteria.gyr_std_dps)


def _pose_error_deg(acc: NDArray[np.float64], gravity: tuple[float, float, float]) -> float:
    m = acc.mean(axis=0)
    norm = float(np.linalg.norm(m))
    if norm == 0.0 or not np.isfinite(norm):
        return 180.0
    c = float(np.dot(m / norm, np.asarray(gravity)))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def static_since(
    values: NDArray[np.float64],
    *,
    step: Step,
    sensor_model: str,
    rate_hz: float,
    criteria: StaticCriteria,
) -> int | None:
    """Index from which the last ``min_static_s`` of ``values`` are still (and in pose).

    ``None`` when the tail of the data is not (yet) static long enough. For ``rate`` steps the
    gyro is judged by its steadiness about the commanded rate (same threshold).
    """
    need = max(1, round(criteria.min_static_s * rate_hz))
    window = max(2, round(criteria.window_s * rate_hz))
    if values.shape[0] < max(need, window):
        return None
    tail = values[-need:]
    acc, gyr = to_nominal(tail, sensor_model=sensor_model)
    still = _still(acc, gyr, window=min(window, need), criteria=criteria)
    if still.size == 0 or not bool(still.all()):
        return None
    if step.gravity is not None and _pose_error_deg(acc, step.gravity) > criteria.pose_tol_deg:
        return None
    return values.shape[0] - need


def assess_take(
    values: NDArray[np.float64],
    *,
    step: Step,
    sensor_model: str,
    rate_hz: float,
    frames_lost: int,
    criteria: StaticCriteria,
) -> TakeVerdict:
    """Judge a recorded take: enough frames, few drops, not saturated, still, in pose."""
    model = get_sensor_model(sensor_model)
    n = values.shape[0]
    expected = n + frames_lost
    if n < max(2, round(0.5 * step.duration_s * rate_hz)):
        return TakeVerdict(False, f"only {n} frames received for a {step.duration_s:g} s step")
    if expected and frames_lost / expected > criteria.max_drop_frac:
        return TakeVerdict(
            False,
            f"too many dropped frames ({frames_lost} of {expected}, "
            f"limit {100 * criteria.max_drop_frac:g} %)",
        )
    acc_raw, gyr_raw = values[:, 0:3], values[:, 3:6]
    sat_acc = (acc_raw <= model.acc.rail_low) | (acc_raw >= model.acc.rail_high)
    sat_gyr = (gyr_raw <= model.gyr.rail_low) | (gyr_raw >= model.gyr.rail_high)
    if bool(sat_acc.any() or sat_gyr.any()):
        return TakeVerdict(False, "saturated: a channel reached its output rail")
    if step.kind in ("static", "rate"):
        acc, gyr = to_nominal(values, sensor_model=sensor_model)
        window = max(2, round(criteria.window_s * rate_hz))
        still = _still(acc, gyr, window=min(window, n), criteria=criteria)
        if still.size and not bool(still.all()):
            return TakeVerdict(False, "the unit moved during the step")
        if step.gravity is not None:
            err = _pose_error_deg(acc, step.gravity)
            if err > criteria.pose_tol_deg:
                return TakeVerdict(
                    False, f"wrong pose: gravity {err:.0f} deg from the commanded direction"
                )
    return TakeVerdict(True)
