"""Synthetic recordings for the segment and axis-fit tests (and checks of the builder itself).

A recording is a list of items played in order from an initial orientation:

``("hold", seconds)``                       still in the current orientation
``("turn", axis, angle_deg, seconds)``      a rotation about a body axis with a cosine angle profile
``("spin", axis, rate_dps, seconds)``       a rate-table plateau (axis vertical, gravity constant),
                                            reached with a cosine ramp of ``ramp_s`` from the
                                            previous rate
Noise is band-limited: white noise through a first-order low-pass (an AR(1) process).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import polars as pl
from scipy.signal import lfilter

from strapcal.models import G0
from strapcal.schemas import SAMPLES, SESSIONS

AXIS = {
    "x": np.array([1.0, 0.0, 0.0]),
    "y": np.array([0.0, 1.0, 0.0]),
    "z": np.array([0.0, 0.0, 1.0]),
}


def rot(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rotation matrix about ``axis`` (Rodrigues)."""
    k = axis / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle_rad) * kx + (1 - np.cos(angle_rad)) * kx @ kx


def ar1_noise(rng: np.random.Generator, n: int, k: int, *, sigma: float, fc: float, fs: float):
    """Stationary AR(1) noise (first-order low-pass of white noise), std ``sigma``."""
    phi = float(np.exp(-2 * np.pi * fc / fs))
    w = rng.standard_normal((n, k)) * sigma * np.sqrt(1 - phi * phi)
    zi = rng.standard_normal(k) * sigma * phi  # start in the stationary distribution
    out, _ = lfilter([1.0], [1.0, -phi], w, axis=0, zi=zi[None, :])
    return out


@dataclass
class Recording:
    t: np.ndarray
    acc_g: np.ndarray  # (n, 3) true specific force in g
    gyr_dps: np.ndarray  # (n, 3) true rate
    holds: list[tuple[int, int]] = field(default_factory=list)  # [i0, i1) still intervals
    holds_g: list[np.ndarray] = field(default_factory=list)  # gravity direction of each hold
    turns: list[tuple[int, int, str, float]] = field(default_factory=list)
    spins: list[tuple[int, int, np.ndarray]] = field(default_factory=list)  # plateau, rate vector


def build(items, *, fs: float = 200.0, g0=(0.0, 0.0, 1.0), ramp_s: float = 0.5) -> Recording:
    """Noise-free recording from an item list (see module docstring)."""
    g = np.asarray(g0, dtype=float)
    acc, gyr = [], []
    rec = Recording(t=np.zeros(0), acc_g=np.zeros((0, 3)), gyr_dps=np.zeros((0, 3)))
    i = 0
    w_prev = np.zeros(3)
    for item in items:
        kind = item[0]
        if kind == "hold":
            n = int(round(item[1] * fs))
            acc.append(np.tile(g, (n, 1)))
            gyr.append(np.zeros((n, 3)))
            rec.holds.append((i, i + n))
            rec.holds_g.append(g.copy())
            w_prev = np.zeros(3)
        elif kind == "turn":
            _, ax, ang, dur = item
            n = int(round(dur * fs))
            u = (np.arange(n) + 0.5) / n
            phi = np.radians(ang) * (0.5 - 0.5 * np.cos(np.pi * u))  # cosine profile
            dphi = np.radians(ang) * 0.5 * np.pi * np.sin(np.pi * u) / dur  # rad/s
            a = np.stack([rot(AXIS[ax], -p) @ g for p in phi])  # body sees gravity turn back
            acc.append(a)
            gyr.append(np.degrees(dphi)[:, None] * AXIS[ax][None, :])
            rec.turns.append((i, i + n, ax, float(ang)))
            g = rot(AXIS[ax], -np.radians(ang)) @ g
        elif kind == "spin":
            _, ax, rate, dur = item
            w_new = AXIS[ax] * rate
            nr = int(round(ramp_s * fs))
            s = 0.5 - 0.5 * np.cos(np.pi * (np.arange(nr) + 0.5) / nr)
            n = int(round(dur * fs))
            acc.append(np.tile(g, (nr + n, 1)))
            gyr.append(np.vstack([w_prev + s[:, None] * (w_new - w_prev), np.tile(w_new, (n, 1))]))
            rec.spins.append((i + nr, i + nr + n, w_new))
            w_prev = w_new
            n = nr + n
        else:
            raise ValueError(kind)
        i += n
    rec.acc_g = np.vstack(acc)
    rec.gyr_dps = np.vstack(gyr)
    rec.t = np.arange(i) / fs
    return rec


def samples_frame(
    rec: Recording,
    *,
    seed: int = 1,
    acc_sigma_g: float = 0.003,
    gyr_sigma_dps: float = 0.1,
    fc: float = 20.0,
    fs: float = 200.0,
    acc_scale: float = G0,
    acc_offset: float = 0.0,
    gyr_scale: float = 1.0,
    gyr_offset: float = 0.0,
    acc_clip: tuple[float, float] = (-np.inf, np.inf),
    unit: str = "u1",
    session: str = "s1",
) -> pl.DataFrame:
    """Raw SAMPLES frame: ``raw = offset + scale * physical + noise`` (noise in physical units)."""
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    n = rec.t.size
    a = rec.acc_g + ar1_noise(rng, n, 3, sigma=acc_sigma_g, fc=fc, fs=fs)
    w = rec.gyr_dps + ar1_noise(rng, n, 3, sigma=gyr_sigma_dps, fc=fc, fs=fs)
    a_raw = np.clip(acc_offset + acc_scale * a, *acc_clip)
    w_raw = gyr_offset + gyr_scale * w
    return pl.DataFrame(
        {
            "unit": [unit] * n,
            "session": [session] * n,
            "t": rec.t,
            **{f"acc_{c}": a_raw[:, j] for j, c in enumerate("xyz")},
            **{f"gyr_{c}": w_raw[:, j] for j, c in enumerate("xyz")},
            "temp_c": np.full(n, 25.0),
            "step": [None] * n,
        },
        schema=SAMPLES,
    )


def sessions_frame(
    *,
    protocol_yaml: str | None,
    protocol: str = "test",
    sensor_model: str = "si",
    acc_raw_unit: str = "m/s^2",
    gyr_raw_unit: str = "deg/s",
    fs: float = 200.0,
    unit: str = "u1",
    session: str = "s1",
) -> pl.DataFrame:
    return pl.DataFrame(
        {
            "unit": [unit],
            "session": [session],
            "date": ["2026-12-12"],
            "sensor_model": [sensor_model],
            "sensor_model_yaml": [None],
            "device_id": [None],
            "acc_raw_unit": [acc_raw_unit],
            "gyr_raw_unit": [gyr_raw_unit],
            "sample_rate_hz": [fs],
            "protocol": [protocol],
            "protocol_yaml": [protocol_yaml],
            "temperature_setpoint_c": [None],
            "operator": [None],
            "notes": [None],
            "source_hash": ["0" * 64],
        },
        schema=SESSIONS,
    )


#: Six poses from +z up: +z, -x, +x, -y, +y, -z (gravity directions as read by the triad).
SIX_POSE = [
    ("hold", 3.0),
    ("turn", "y", 90.0, 1.5),
    ("hold", 3.0),
    ("turn", "y", 180.0, 2.0),
    ("hold", 3.0),
    ("turn", "z", 90.0, 1.5),
    ("hold", 3.0),
    ("turn", "z", 180.0, 2.0),
    ("hold", 3.0),
    ("turn", "x", 90.0, 1.5),
    ("hold", 3.0),
]
SIX_POSE_GRAVITY = ["+z", "-x", "+x", "-y", "+y", "-z"]


def test_builder_gravity_unit_norm_and_gyro_integrates_to_turn_angle() -> None:
    rec = build(SIX_POSE)
    assert np.allclose(np.linalg.norm(rec.acc_g, axis=1), 1.0)
    for i0, i1, ax, ang in rec.turns:
        integ = rec.gyr_dps[i0:i1].sum(axis=0) / 200.0
        assert abs(integ["xyz".index(ax)] - ang) < 1e-3  # midpoint rule on a cosine profile
    expected = [(1 if e[0] == "+" else -1) * AXIS[e[1]] for e in SIX_POSE_GRAVITY]
    assert np.allclose(np.array(rec.holds_g), np.array(expected), atol=1e-12)
