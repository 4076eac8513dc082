"""Simulating one recording session of a unit following a protocol.

Motion
------
The world frame has ``z`` up; the unit's attitude ``R`` maps platform to world axes, and an ideal
accelerometer triad at rest reads ``F^p = |g| R^T e_z`` (the protocol's ``gravity`` convention).
The schedule is cut into pieces, each a rotation about one platform-fixed axis ``a``::

    R(tau) = R_0 Rot(a, phi(tau)),   w^p(tau) = a dphi/dtau,   F^p(tau) = |g| Rot(a, -phi) R_0^T e_z

so the gyro sees exactly the rate whose integral is the attitude change (rotation about the
sensor's origin: no lever arm, no centripetal acceleration). Profiles:

* hold: ``phi = 0``;
* slew between static poses and commanded rotations: minimum-jerk
  ``phi = theta (10 u^3 - 15 u^4 + 6 u^5)``, ``u = tau / T`` (zero rate and acceleration at both
  ends); slews take the shortest rotation between the two attitudes and last
  ``slew_base_s + angle / slew_rate_dps``;
* rate-table spin, spin-up and spin-down: ``dphi/dtau`` linear from ``w_0`` to ``w_1`` at
  ``spin_accel_dps2`` (plateaus: constant).

A static pose with commanded gravity ``g`` is reached by the smallest rotation from the previous
attitude that makes ``R^T e_z = g``; then a random **mount error** ``E`` (rotation vector with
``mount_error_deg`` rms total angle) is applied, ``R = R_cmd E``, so the true gravity is
``E^T g``. Consecutive rate steps with the same spin axis and gravity share one mount (the rate is
ramped directly between plateaus), as do consecutive static steps with the same gravity. Rate and
rotation axes get the same mount error as the pose they start from. A known rotation (hand turn)
turns through its commanded angle plus a random **turn error** of standard deviation
``turn_error_deg`` (0 by default: exact turns). Poses with unknown gravity
(hand-held) are drawn uniformly at random; a free rotation step (no angle) is the slew to the
next step's pose over the step's duration.

Sensor
------
True ``F^p`` and ``w^p`` (+ optional g-sensitivity ``G F^p / g0``) go through the inverse triad
models (Eq. 14, 15) with the unit's parameters at the current temperature, giving per-axis outputs
``F_o`` and ``w_o``. Band-limited noise is added per axis: white Gaussian noise of standard
deviation ``N sqrt(fs / 2)`` (one-sided PSD ``N^2`` up to Nyquist) passed through a Butterworth
low-pass of order ``noise_filter_order`` at the sensor bandwidth (``scipy.signal.butter``,
``sosfilt``, with a discarded warm-up of ``10 / B`` s). Its DC gain is 1, so the PSD below the
bandwidth equals the density ``N``; order 1 (default) is the single-pole output filter of the
ADXL202 / ADXRS150 (noise-equivalent bandwidth ``pi B / 2``). When ``B >= 0.45 fs`` the noise
is left white. (With this one-sided density the Allan deviation of the white part is
``N / sqrt(2 tau)``.) Long-correlation noise of the unit (:class:`strapcal.sim.Preset`), per axis
and with the white noise: a random walk, the cumulative sum of ``N(0, K^2 / fs)`` increments
(starting from zero; Allan deviation ``K sqrt(tau / 3)``), and a bias instability, the sum of
three first-order Gauss-Markov processes with time constants ``T / 10``, ``T``, ``10 T``, each of
stationary standard deviation ``B / 0.6973`` and drawn from its stationary distribution at the
first sample (exact discretisation ``x_k = phi x_(k-1) + sigma sqrt(1 - phi^2) w_k``,
``phi = exp(-1 / (fs T_i))``). Their summed Allan deviation approximates a flicker floor: within
10 % of ``B`` for ``0.1 T <= tau <= 35 T`` (within 20 % for ``0.065 T <= tau <= 50 T``); below it
rises as ``sqrt(tau)``, above it falls as ``1 / sqrt(tau)``. The level ``0.6973`` maximises the
10 % range (the Allan variance of a unit Gauss-Markov process is
``(2u - 3 + 4 e^-u - e^-2u) / u^2`` at ``u = tau / T_i``). Raw outputs are the per-axis affine
conversion (Eq. 9, 16)
``D = S_f F_o / g0 + b``, ``V = S_f w_o + b``, then quantised to the preset's step and clipped at
the output rails.

Temperature
-----------
The chamber set-point is a step's ``temperature_c``, else the protocol option
``temperature_ramp_c`` (a piecewise-linear profile through knots equally spaced over the
session), else the session temperature. The unit follows it with a first-order lag
(``thermal_tau_s``), starting at the session temperature (else the first set-point). Triad
parameters vary as polynomials in ``T - T_ref``; biases also carry a heating-versus-cooling
hysteresis (a play operator in ``[-1, 1]`` moving by ``dT / hysteresis_span_c``). The ``temp_c``
channel is the unit temperature plus noise, quantised.

Random streams
--------------
A session's streams are children of ``SeedSequence([seed, stable_int(unit),
stable_int(session)])``: 0 mount errors, 1 poses, 2 accelerometer white noise, 3 gyro white
noise, 4 temperature channel, 5 timing, and 6/7 accelerometer bias instability / random walk,
8/9 gyro bias instability / random walk. Children 6-9 are only used for a term that is
non-zero, so a unit without long-correlation noise draws exactly the numbers it drew before those
terms existed, and switching one term on leaves every other term's samples unchanged.

Timing
------
The sensor samples uniformly at ``fs``; recorded timestamps carry optional Gaussian jitter
(clipped to ``+-0.4 / fs`` so they stay increasing) and a fraction of samples can be dropped.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import polars as pl
from numpy.typing import NDArray

from strapcal.datasets import SessionMeta, validate_id
from strapcal.errors import ConfigError
from strapcal.models import G0
from strapcal.protocols.model import Protocol
from strapcal.sim.truth import UnitTruth, stable_int

__all__ = [
    "MAX_MOUNT_ERROR_DEG",
    "MAX_SAMPLE_RATE_HZ",
    "MAX_SESSION_SAMPLES",
    "SEGMENT_TRUTH",
    "TEMPERATURE_RANGE_C",
    "SimOptions",
    "SimSession",
    "check_sample_rate",
    "check_temperature",
    "simulate_session",
]

Array = NDArray[np.float64]

#: Highest sample rate the simulator accepts, Hz (MEMS IMUs output at most a few tens of kHz).
MAX_SAMPLE_RATE_HZ = 100_000.0
#: Most samples one simulated session may hold: about 330 bytes each while it is built, so at most
#: about 1.6 GB (a 3150 s thermal schedule at 1.5 kHz, or 50 s at 100 kHz).
MAX_SESSION_SAMPLES = 5_000_000
#: Simulated temperatures, degC: wider than any MEMS part's operating range, bounded all the same.
TEMPERATURE_RANGE_C = (-100.0, 200.0)
#: Largest RMS mount error of a pose, deg: a pose further off than that is another pose.
MAX_MOUNT_ERROR_DEG = 45.0


def check_sample_rate(value: Any, *, what: str = "sample_rate_hz") -> float:
    """``value`` as a sample rate in Hz, or a one-line error naming ``what`` and the range.

    >>> check_sample_rate(200)
    200.0
    >>> check_sample_rate(1e9, what="--sample-rate")
    Traceback (most recent call last):
    ...
    strapcal.errors.ConfigError: --sample-rate must be a number of Hz in (0, 100000], got 1000000000.0
    """
    ok = isinstance(value, int | float) and not isinstance(value, bool)
    if ok and math.isfinite(value) and 0 < value <= MAX_SAMPLE_RATE_HZ:
        return float(value)
    raise ConfigError(
        f"{what} must be a number of Hz in (0, {MAX_SAMPLE_RATE_HZ:g}], got {value!r}"
    )


def check_temperature(value: Any, *, what: str = "temperature_c") -> float:
    """``value`` as a temperature in degC within :data:`TEMPERATURE_RANGE_C`, or a one-line error."""
    low, high = TEMPERATURE_RANGE_C
    ok = isinstance(value, int | float) and not isinstance(value, bool)
    if ok and math.isfinite(value) and low <= value <= high:
        return float(value)
    raise ConfigError(f"{what} must be a temperature in [{low:g}, {high:g}] degC, got {value!r}")


_E_Z = np.array([0.0, 0.0, 1.0])
_RAD = math.pi / 180.0

#: Schema of the truth segment table (one row per protocol step).
SEGMENT_TRUTH: dict[str, pl.DataType] = {
    "step": pl.Int32(),
    "kind": pl.String(),
    "label": pl.String(),
    "i_start": pl.Int64(),
    "i_end": pl.Int64(),
    "n": pl.Int64(),
    "t_start": pl.Float64(),
    "t_end": pl.Float64(),
    # true specific force at rest (gravity reading, m/s^2, platform frame) at step start / end
    "grav_x": pl.Float64(),
    "grav_y": pl.Float64(),
    "grav_z": pl.Float64(),
    "grav_end_x": pl.Float64(),
    "grav_end_y": pl.Float64(),
    "grav_end_z": pl.Float64(),
    # true rate vector (deg/s, platform frame): plateau rate, or mean rate of a rotation
    "rate_x": pl.Float64(),
    "rate_y": pl.Float64(),
    "rate_z": pl.Float64(),
    # true rotation axis (unit vector, platform frame) and angle turned during the step (deg)
    "axis_x": pl.Float64(),
    "axis_y": pl.Float64(),
    "axis_z": pl.Float64(),
    "angle_deg": pl.Float64(),
    "mount": pl.Int32(),
    "mount_error_deg": pl.Float64(),
    "temp_c": pl.Float64(),
    "temp_setpoint_c": pl.Float64(),
}


@dataclass(frozen=True)
class SimOptions:
    """Simulation switches and schedule timing (see module docstring).

    Attributes
    ----------
    noise, quantise, clip, thermal, g_sensitivity
        Switch noise, quantisation, rail clipping, temperature dependence and gyro g-sensitivity.
    mount_error_deg
        Rms total angle of the random mount error of each new pose (0 for none).
    turn_error_deg
        Standard deviation of the angle error of each known rotation step (0 for none).
    gravity_m_s2
        Local gravity magnitude.
    slew_base_s, slew_rate_dps
        Slew duration ``slew_base_s + angle / slew_rate_dps``.
    spin_accel_dps2
        Rate-table angular acceleration of spin-up, spin-down and rate changes.
    lead_in_s
        Rest in the first pose before the first step.
    ambient_c
        Session temperature when neither the call nor the protocol gives one.
    jitter_s, drop_fraction
        Timestamp jitter (standard deviation) and fraction of dropped samples.
    noise_filter_order
        Order of the Butterworth low-pass shaping the noise.
    date
        Date written into the session metadata (fixed, so output bytes are reproducible).
    """

    noise: bool = True
    quantise: bool = True
    clip: bool = True
    thermal: bool = True
    g_sensitivity: bool = False
    mount_error_deg: float = 0.5
    turn_error_deg: float = 0.0
    gravity_m_s2: float = G0
    slew_base_s: float = 0.3
    slew_rate_dps: float = 90.0
    spin_accel_dps2: float = 300.0
    lead_in_s: float = 0.0
    ambient_c: float = 25.0
    jitter_s: float = 0.0
    drop_fraction: float = 0.0
    noise_filter_order: int = 1
    date: str = "2000-01-01"

    def __post_init__(self) -> None:
        checks = (
            ("mount_error_deg", 0 <= self.mount_error_deg <= MAX_MOUNT_ERROR_DEG),
            ("turn_error_deg", 0 <= self.turn_error_deg <= MAX_MOUNT_ERROR_DEG),
            ("gravity_m_s2", self.gravity_m_s2 > 0),
            ("slew_base_s", self.slew_base_s > 0),
            ("slew_rate_dps", self.slew_rate_dps > 0),
            ("spin_accel_dps2", self.spin_accel_dps2 > 0),
            ("lead_in_s", self.lead_in_s >= 0),
            ("jitter_s", self.jitter_s >= 0),
            ("drop_fraction", 0 <= self.drop_fraction < 0.5),
            ("noise_filter_order", 1 <= self.noise_filter_order <= 8),
            ("ambient_c", TEMPERATURE_RANGE_C[0] <= self.ambient_c <= TEMPERATURE_RANGE_C[1]),
        )
        for name, ok in checks:
            value = getattr(self, name)
            if not (ok and math.isfinite(float(value))):
                raise ConfigError(f"SimOptions.{name}: invalid value {value!r}")

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form."""
        return asdict(self)


@dataclass(frozen=True)
class SimSession:
    """One simulated session.

    Attributes
    ----------
    samples
        Raw samples: ``t, acc_x..z, gyr_x..z, temp_c, step`` (the SAMPLES contract without
        ``unit``/``session``); ``step`` is null during transitions.
    segments
        Truth per protocol step (:data:`SEGMENT_TRUTH`), indices into ``samples``.
    meta
        Session metadata (``content_hashes`` empty; the writer fills them).
    truth
        JSON-able dict of the unit truth, the options and the session's drawn quantities.
    unit_truth
        The unit's :class:`~strapcal.sim.truth.UnitTruth`.
    """

    samples: pl.DataFrame
    segments: pl.DataFrame
    meta: SessionMeta
    truth: dict[str, Any]
    unit_truth: UnitTruth = field(repr=False)


# ----------------------------------------------------------------------------------- rotations
def _rot(axis: Array, angle: float) -> Array:
    """Rodrigues: rotation matrix about unit ``axis`` by ``angle`` (rad)."""
    x, y, z = axis
    c, s = math.cos(angle), math.sin(angle)
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def _rotvec(vec: Array) -> Array:
    angle = float(np.linalg.norm(vec))
    if angle < 1e-15:
        return np.eye(3)
    return _rot(vec / angle, angle)


def _orthonormal(r: Array) -> Array:
    """The rotation matrix nearest to ``r`` (removes round-off drift of chained products)."""
    # one Newton step of the polar decomposition: enough for round-off-level drift
    return 0.5 * (r + np.linalg.inv(r).T)


def _cross(a: Array, b: Array) -> Array:
    """Cross product of two 3-vectors (cheaper than ``np.cross`` for single vectors)."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def _log(r: Array) -> tuple[Array, float]:
    """Axis (unit) and angle (rad, in [0, pi]) of rotation matrix ``r``.

    Uses ``R = I cos(t) + sin(t) [a]x + (1 - cos(t)) a a^T``: the skew part gives ``sin(t) a``
    (well conditioned up to 90 deg), the symmetric part ``(1 - cos(t)) a a^T`` beyond.
    """
    cos = (float(r[0, 0] + r[1, 1] + r[2, 2]) - 1.0) / 2.0
    vee = 0.5 * np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    angle = math.atan2(float(np.linalg.norm(vee)), cos)
    cos = max(-1.0, min(1.0, cos))
    if angle < 1e-12:
        return np.array([1.0, 0.0, 0.0]), 0.0
    if angle < math.pi / 2:
        return vee / np.linalg.norm(vee), angle
    outer = (0.5 * (r + r.T) - np.eye(3) * cos) / (1.0 - cos)
    k = int(np.argmax(np.diag(outer)))
    axis = outer[:, k] / math.sqrt(outer[k, k])
    if float(axis @ vee) < 0:
        axis = -axis
    return axis / np.linalg.norm(axis), angle


def _align(r_prev: Array, g_cmd: Array) -> Array:
    """Attitude closest to ``r_prev`` whose gravity reading direction is ``g_cmd``."""
    d_prev = r_prev.T @ _E_Z
    cross = _cross(g_cmd, d_prev)
    s, c = float(np.linalg.norm(cross)), float(np.dot(g_cmd, d_prev))
    if s < 1e-12:
        if c > 0:
            return r_prev.copy()
        # antiparallel: turn half a turn about the body axis most perpendicular to g
        perp = np.eye(3)[int(np.argmin(np.abs(g_cmd)))]
        axis = _cross(g_cmd, perp)
        return r_prev @ _rot(axis / np.linalg.norm(axis), math.pi)
    return r_prev @ _rot(cross / s, math.atan2(s, c))


def _random_attitude(rng: np.random.Generator) -> Array:
    q = rng.standard_normal(4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


# ------------------------------------------------------------------------------------ schedule
@dataclass
class _Piece:
    t0: float
    dur: float
    r0: Array  # attitude at piece start
    axis: Array  # platform-frame rotation axis
    theta: float = 0.0  # minimum-jerk angle (rad)
    w0: float = 0.0  # linear-rate profile start (rad/s)
    w1: float = 0.0  # linear-rate profile end (rad/s)
    step: int = -1
    setpoint: float | None = None

    def end_attitude(self) -> Array:
        phi = self.theta + 0.5 * (self.w0 + self.w1) * self.dur
        return self.r0 @ _rot(self.axis, phi)


@dataclass
class _StepTruth:
    mount: int
    mount_error_deg: float
    axis: Array | None = None
    rate_dps: float = 0.0
    angle_deg: float = 0.0
    pieces: list[int] = field(default_factory=list)


@dataclass
class _Planner:
    options: SimOptions
    rng_mount: np.random.Generator
    rng_pose: np.random.Generator
    pieces: list[_Piece] = field(default_factory=list)
    t: float = 0.0
    r: Array = field(default_factory=lambda: np.eye(3))
    spin_axis: Array | None = None  # axis of the current spin (rate table), platform frame
    spin_rate: float = 0.0  # rad/s
    mount: int = -1
    mount_err: Array = field(default_factory=lambda: np.eye(3))
    mount_err_deg: float = 0.0
    mount_key: tuple[Any, ...] | None = None

    def add(self, piece: _Piece) -> int:
        self.pieces.append(piece)
        self.t = piece.t0 + piece.dur
        self.r = _orthonormal(piece.end_attitude())
        return len(self.pieces) - 1

    def spin_to(self, rate: float, axis: Array, setpoint: float | None) -> None:
        delta = abs(rate - self.spin_rate)
        if delta < 1e-15:
            return
        dur = delta / (self.options.spin_accel_dps2 * _RAD)
        self.add(_Piece(self.t, dur, self.r, axis, w0=self.spin_rate, w1=rate, setpoint=setpoint))
        self.spin_rate = rate
        self.spin_axis = axis if rate != 0.0 else None

    def spin_down(self, setpoint: float | None) -> None:
        if self.spin_axis is not None:
            self.spin_to(0.0, self.spin_axis, setpoint)
        self.spin_axis, self.spin_rate = None, 0.0

    def new_mount(self) -> None:
        sd = self.options.mount_error_deg * _RAD / math.sqrt(3.0)
        vec = self.rng_mount.standard_normal(3) * sd
        self.mount += 1
        self.mount_err = _rotvec(vec)
        self.mount_err_deg = float(np.linalg.norm(vec)) / _RAD

    def slew_to(
        self, r_target: Array, setpoint: float | None, *, dur: float | None = None, step: int = -1
    ) -> int | None:
        axis, angle = _log(self.r.T @ r_target)
        if dur is None:
            if angle < 1e-12:
                return None
            dur = self.options.slew_base_s + (angle / _RAD) / self.options.slew_rate_dps
        return self.add(
            _Piece(self.t, dur, self.r, axis, theta=angle, step=step, setpoint=setpoint)
        )

    def target(self, gravity: tuple[float, float, float] | None) -> Array:
        """A new mount: the commanded pose for ``gravity`` (closest to the current attitude)
        times a fresh mount error; a uniformly random attitude when ``gravity`` is unknown."""
        self.new_mount()
        if gravity is None:
            self.mount_err, self.mount_err_deg = np.eye(3), 0.0
            return _random_attitude(self.rng_pose)
        return _align(self.r, np.asarray(gravity)) @ self.mount_err

    def go(self, r_target: Array, setpoint: float | None, *, first: bool) -> None:
        """Move to ``r_target``: directly at the session start (plus the lead-in), else a slew."""
        if first:
            self.r = r_target
            if self.options.lead_in_s > 0:
                self.add(_Piece(0.0, self.options.lead_in_s, self.r, _E_Z, setpoint=setpoint))
        else:
            self.slew_to(r_target, setpoint)


def _plan(
    protocol: Protocol, options: SimOptions, setpoints: list[float | None], rngs: tuple[Any, Any]
) -> tuple[_Planner, list[_StepTruth]]:
    """Cut the protocol into motion pieces (see module docstring)."""
    plan = _Planner(options, rngs[0], rngs[1])
    plan.r = _random_attitude(plan.rng_pose)
    steps = protocol.steps
    truths: list[_StepTruth] = []
    pending = False  # the pose of this step was already reached by a free rotation
    for i, step in enumerate(steps):
        sp = setpoints[i]
        first = i == 0
        st = _StepTruth(mount=plan.mount, mount_error_deg=plan.mount_err_deg)
        if step.kind == "static":
            plan.spin_down(sp)
            key: tuple[Any, ...] = ("static", step.gravity)
            if pending:
                pending = False
            elif first or step.gravity is None or key != plan.mount_key:
                plan.go(plan.target(step.gravity), sp, first=first)
            plan.mount_key = key if step.gravity is not None else None
            st.mount, st.mount_error_deg = plan.mount, plan.mount_err_deg
            st.pieces.append(
                plan.add(_Piece(plan.t, step.duration_s, plan.r, _E_Z, step=i, setpoint=sp))
            )
        elif step.kind == "rate":
            axis_cmd = np.asarray(step.rate_axis, dtype=np.float64)
            rate = float(step.rate_dps or 0.0) * _RAD
            key = ("rate", step.gravity, step.rate_axis)
            if pending:
                pending = False
            elif first or key != plan.mount_key:
                plan.spin_down(sp)
                if step.gravity is not None:
                    plan.go(plan.target(step.gravity), sp, first=first)
                else:
                    plan.new_mount()
                    plan.mount_err, plan.mount_err_deg = np.eye(3), 0.0
                    if first:
                        plan.go(plan.r, sp, first=True)
            plan.mount_key = key
            axis = plan.mount_err.T @ axis_cmd
            axis /= np.linalg.norm(axis)
            plan.spin_to(rate, axis, sp)
            plan.spin_axis = axis
            st.mount, st.mount_error_deg = plan.mount, plan.mount_err_deg
            st.axis, st.rate_dps = axis, rate / _RAD
            st.angle_deg = rate / _RAD * step.duration_s
            st.pieces.append(
                plan.add(
                    _Piece(
                        plan.t, step.duration_s, plan.r, axis, w0=rate, w1=rate, step=i, setpoint=sp
                    )
                )
            )
        elif step.angle_deg is None or step.rate_axis is None:
            # free rotation by hand to the next step's pose, over this step's duration
            plan.spin_down(sp)
            if first:
                plan.go(plan.r, sp, first=True)
            nxt = steps[i + 1] if i + 1 < len(steps) else None
            reach = nxt is not None and nxt.kind in ("static", "rate")
            tgt = plan.target(nxt.gravity if reach and nxt is not None else None)
            idx = plan.slew_to(tgt, sp, dur=step.duration_s, step=i)
            if reach and nxt is not None:
                pending = True
                plan.mount_key = (
                    ("static", nxt.gravity)
                    if nxt.kind == "static"
                    else ("rate", nxt.gravity, nxt.rate_axis)
                )
            if idx is not None:
                piece = plan.pieces[idx]
                st.axis, st.angle_deg = piece.axis, piece.theta / _RAD
                st.pieces.append(idx)
            st.mount, st.mount_error_deg = plan.mount, plan.mount_err_deg
        else:
            # known rotation (hand or table) through angle_deg about rate_axis
            plan.spin_down(sp)
            if step.gravity is not None and (first or ("static", step.gravity) != plan.mount_key):
                plan.go(plan.target(step.gravity), sp, first=first)
            elif first:
                plan.go(plan.r, sp, first=True)
            plan.mount_key = None
            axis = plan.mount_err.T @ np.asarray(step.rate_axis, dtype=np.float64)
            axis /= np.linalg.norm(axis)
            turned = float(step.angle_deg)
            if options.turn_error_deg > 0:  # drawn only when asked: other sessions unchanged
                turned += float(plan.rng_mount.standard_normal()) * options.turn_error_deg
            st.mount, st.mount_error_deg = plan.mount, plan.mount_err_deg
            st.axis, st.angle_deg = axis, turned
            st.pieces.append(
                plan.add(
                    _Piece(
                        plan.t,
                        step.duration_s,
                        plan.r,
                        axis,
                        theta=turned * _RAD,
                        step=i,
                        setpoint=sp,
                    )
                )
            )
        truths.append(st)
    plan.spin_down(setpoints[-1])
    return plan, truths


# ----------------------------------------------------------------------------------- sampling
def _kinematics(pieces: list[_Piece], t: Array, g: float) -> tuple[Array, Array, NDArray[np.int64]]:
    """Specific force (m/s^2), rate (deg/s) and piece index of every sample time."""
    t0 = np.array([p.t0 for p in pieces])
    idx = np.clip(np.searchsorted(t0, t, side="right") - 1, 0, len(pieces) - 1).astype(np.int64)
    dur = np.array([p.dur for p in pieces])[idx]
    theta = np.array([p.theta for p in pieces])[idx]
    w0 = np.array([p.w0 for p in pieces])[idx]
    w1 = np.array([p.w1 for p in pieces])[idx]
    axis = np.array([p.axis for p in pieces])[idx]
    d0 = np.array([p.r0.T @ _E_Z for p in pieces])[idx]
    tau = np.clip(t - t0[idx], 0.0, dur)
    u = tau / dur
    s = u**3 * (10.0 + u * (-15.0 + 6.0 * u))
    ds = 30.0 * u * u * (1.0 - u) ** 2 / dur
    phi = theta * s + w0 * tau + 0.5 * (w1 - w0) * tau * tau / dur
    dphi = theta * ds + w0 + (w1 - w0) * u
    c, sn = np.cos(phi)[:, None], np.sin(phi)[:, None]
    adot = np.sum(axis * d0, axis=1, keepdims=True)
    f = g * (d0 * c - np.cross(axis, d0) * sn + axis * adot * (1.0 - c))  # Rot(a, -phi) d0
    w = axis * (dphi / _RAD)[:, None]
    return f, w, idx


def _band_noise(
    rng: np.random.Generator, n: int, density: float, bandwidth: float, fs: float, order: int
) -> Array:
    """(n, 3) noise with one-sided PSD ``density^2`` below ``bandwidth`` (see module docstring)."""
    sigma = density * math.sqrt(fs / 2.0)
    if bandwidth >= 0.45 * fs:
        return rng.standard_normal((n, 3)) * sigma
    from scipy.signal import butter, sosfilt

    warm = int(math.ceil(10.0 * fs / bandwidth))
    sos = butter(order, bandwidth, btype="low", fs=fs, output="sos")
    white = rng.standard_normal((n + warm, 3)) * sigma
    return np.asarray(sosfilt(sos, white, axis=0)[warm:], dtype=np.float64)


#: Time constants of the bias-instability Gauss-Markov terms, in units of the correlation time.
_BI_TAU_FACTORS = (0.1, 1.0, 10.0)
#: Allan deviation floor of the sum of those terms, per unit stationary standard deviation.
_BI_LEVEL = 0.6973
#: Children of the session SeedSequence used by the long-correlation noise (module docstring).
DRIFT_STREAMS = {"acc": (6, 7), "gyr": (8, 9)}


def _child(seq: np.random.SeedSequence, k: int) -> np.random.SeedSequence:
    """Child ``k`` of ``seq``, the same as ``seq.spawn(k + 1)[k]`` on a fresh ``seq``."""
    return np.random.SeedSequence(
        seq.entropy, spawn_key=(*seq.spawn_key, k), pool_size=seq.pool_size
    )


def _drift_noise(
    streams: tuple[np.random.SeedSequence, np.random.SeedSequence],
    n: int,
    fs: float,
    *,
    bias_instability: float,
    tau_s: float,
    random_walk: float,
) -> Array | None:
    """(n, 3) bias instability + random walk (module docstring), ``None`` when both are 0.

    ``streams`` seeds the bias instability and the random walk; a term that is 0 creates no
    generator and draws nothing.
    """
    if bias_instability <= 0.0 and random_walk <= 0.0:
        return None
    out = np.zeros((n, 3))
    dt = 1.0 / fs
    if bias_instability > 0.0:
        from scipy.signal import lfilter

        rng = np.random.default_rng(streams[0])
        sigma = bias_instability / _BI_LEVEL
        for factor in _BI_TAU_FACTORS:
            tc = factor * tau_s
            phi = math.exp(-dt / tc)
            gain = sigma * math.sqrt(-math.expm1(-2.0 * dt / tc))
            x_prev = rng.standard_normal(3) * sigma  # stationary start
            w = rng.standard_normal((n, 3))
            x, _ = lfilter([gain], [1.0, -phi], w, axis=0, zi=(phi * x_prev)[None, :])
            out += x
    if random_walk > 0.0:
        rng = np.random.default_rng(streams[1])
        out += np.cumsum(rng.standard_normal((n, 3)) * (random_walk * math.sqrt(dt)), axis=0)
    return out


def _play(temp: Array, t: Array, span: float) -> Array:
    """Play-operator hysteresis state in [-1, 1] of the temperature history (1 s grid)."""
    grid = np.arange(t[0], t[-1] + 1.0, 1.0)
    tg = np.interp(grid, t, temp)
    state = np.empty_like(grid)
    s = 0.0
    prev = tg[0]
    for k, value in enumerate(tg):
        s = min(1.0, max(-1.0, s + (value - prev) / span))
        prev = value
        state[k] = s
    return np.interp(t, grid, state)


def _params_rows(
    p: tuple[float, ...],
    c1: tuple[float, ...],
    c2: tuple[float, ...],
    dt: Array | None,
    hyst: tuple[float, float, float],
    state: Array | None,
    bias_slice: slice,
) -> Array:
    base = np.asarray(p, dtype=np.float64)[None, :]
    if dt is None:
        return base
    # p(T) = p + c1 (T - T_ref) + c2 (T - T_ref)^2
    out = np.outer(dt, np.asarray(c1, dtype=np.float64))
    out += np.outer(dt * dt, np.asarray(c2, dtype=np.float64))
    out += base
    if state is not None:
        out[:, bias_slice] += np.asarray(hyst)[None, :] * state[:, None]
    return out


def _acc_inverse_rows(p: Array, f_p: Array) -> Array:
    """Eq. (14) inverted row by row (parameters may vary per sample; see models.acc_inverse)."""
    t_yz, t_xy, t_zx = p[:, 0], p[:, 1], p[:, 2]
    b, ds, snl = p[:, 3:6], p[:, 6:9], p[:, 9:12]
    u = np.empty_like(f_p)
    # forward substitution with M_a of Eq. (6)
    u[:, 0] = f_p[:, 0]
    u[:, 1] = f_p[:, 1] - t_yz * u[:, 0]
    u[:, 2] = f_p[:, 2] + t_xy * u[:, 0] - t_zx * u[:, 1]
    u *= 1.0 + ds
    c = u - b
    disc = 1.0 + 4.0 * snl * c
    if np.any(disc < 0):
        raise ConfigError("simulated specific force outside the invertible range of S_nl")
    return 2.0 * c / (1.0 + np.sqrt(disc))


def _gyr_inverse_rows(p: Array, w_p: Array) -> Array:
    """Eq. (15) inverted row by row."""
    if p.shape[0] == 1 or np.all(p[:, :6] == p[0, :6]):
        m = np.array(
            [
                [1.0, -p[0, 1], p[0, 2]],
                [p[0, 0], 1.0, -p[0, 5]],
                [p[0, 3], p[0, 4], 1.0],
            ]
        )  # Eq. (7)
        u = np.linalg.solve(m, w_p.T).T
    else:
        # rows of M_g (Eq. 7) per sample; M^-1 w = (w_0 r1 x r2 + w_1 r2 x r0 + w_2 r0 x r1) / det
        one = np.ones(p.shape[0])
        r0 = np.stack([one, -p[:, 1], p[:, 2]], axis=1)
        r1 = np.stack([p[:, 0], one, -p[:, 5]], axis=1)
        r2 = np.stack([p[:, 3], p[:, 4], one], axis=1)
        c12, c20, c01 = np.cross(r1, r2), np.cross(r2, r0), np.cross(r0, r1)
        det = np.sum(r0 * c12, axis=1, keepdims=True)
        u = (w_p[:, 0:1] * c12 + w_p[:, 1:2] * c20 + w_p[:, 2:3] * c01) / det
    return u * (1.0 + p[:, 9:12]) - p[:, 6:9]


def _setpoints(protocol: Protocol, default: float) -> list[float | None]:
    return [s.temperature_c for s in protocol.steps] or [default]


def _ramp(protocol: Protocol) -> list[float] | None:
    knots = protocol.options.get("temperature_ramp_c")
    if knots is None:
        return None
    if (
        not isinstance(knots, list)
        or len(knots) < 2
        or not all(isinstance(k, int | float) and not isinstance(k, bool) for k in knots)
    ):
        raise ConfigError(
            f"protocol {protocol.name!r}: options.temperature_ramp_c must be a list of at "
            f"least two temperatures, got {knots!r}"
        )
    return [float(k) for k in knots]


def simulate_session(
    truth: UnitTruth,
    protocol: Protocol,
    *,
    session: str,
    seed: int,
    sample_rate_hz: float | None = None,
    temperature_c: float | None = None,
    options: SimOptions | None = None,
) -> SimSession:
    """Simulate ``truth`` recorded while following ``protocol``.

    Parameters
    ----------
    truth
        The unit (:func:`strapcal.sim.draw_unit`).
    protocol
        The schedule (:func:`strapcal.protocols.get`).
    session
        Session id (a path component); with ``seed`` and the unit id it seeds the session's
        random streams (``SeedSequence([seed, stable_int(unit), stable_int(session)])``).
    seed
        Fleet seed.
    sample_rate_hz
        Sample rate (default: the preset's).
    temperature_c
        Session (ambient) temperature; steps' set-points override it.
    options
        :class:`SimOptions` (defaults when omitted).

    Returns
    -------
    SimSession

    Examples
    --------
    >>> from strapcal import protocols
    >>> from strapcal.sim import draw_unit, get_preset
    >>> unit = draw_unit(get_preset("paper"), unit="sim-0001", seed=7)
    >>> s = simulate_session(unit, protocols.get("eighteen_position"), session="s1", seed=7)
    >>> s.segments.height, s.samples.columns[:2]
    (18, ['t', 'acc_x'])
    """
    opts = options or SimOptions()
    try:
        validate_id(session, what="session id")
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    fs = check_sample_rate(sample_rate_hz if sample_rate_hz is not None else truth.sample_rate_hz)
    ambient = check_temperature(temperature_c) if temperature_c is not None else opts.ambient_c
    seq = np.random.SeedSequence([int(seed), stable_int(truth.unit), stable_int(session)])
    streams = seq.spawn(6)
    rng_mount, rng_pose, rng_acc, rng_gyr, rng_temp, rng_time = (
        np.random.default_rng(s) for s in streams
    )
    step_setpoints = _setpoints(protocol, ambient)
    planner, step_truths = _plan(protocol, opts, step_setpoints, (rng_mount, rng_pose))
    pieces = planner.pieces
    total = planner.t
    n = int(math.floor(total * fs + 1e-9))
    if n < 2:
        raise ConfigError(
            f"protocol {protocol.name!r} lasts {total:.3g} s: too short for {fs:g} Hz sampling"
        )
    if n > MAX_SESSION_SAMPLES:
        raise ConfigError(
            f"protocol {protocol.name!r} lasts {total:.0f} s: at {fs:g} Hz that is {n} samples, "
            f"more than the {MAX_SESSION_SAMPLES} a simulated session may hold; lower the sample "
            f"rate to at most {math.floor(MAX_SESSION_SAMPLES / total):g} Hz or shorten the protocol"
        )
    t_true = np.arange(n, dtype=np.float64) / fs
    f_p, w_p, idx = _kinematics(pieces, t_true, opts.gravity_m_s2)

    # temperature: chamber set-point, first-order lag, sensor channel
    piece_sp = [p.setpoint for p in pieces]
    # transitions take the set-point of the next step
    nxt: float | None = None
    for k in range(len(pieces) - 1, -1, -1):
        if pieces[k].step >= 0:
            nxt = pieces[k].setpoint
        elif piece_sp[k] is None:
            piece_sp[k] = nxt
    ramp = _ramp(protocol)
    sp_arr = np.array([np.nan if v is None else v for v in piece_sp])[idx]
    if ramp is not None:
        ramp_val = np.interp(t_true, np.linspace(0.0, t_true[-1], len(ramp)), ramp)
        sp_arr = np.where(np.isnan(sp_arr), ramp_val, sp_arr)
    sp_arr = np.where(np.isnan(sp_arr), ambient, sp_arr)
    temp0 = ambient if temperature_c is not None else float(sp_arr[0])
    alpha = math.exp(-1.0 / (fs * truth.thermal_tau_s))
    if np.all(sp_arr == temp0):
        temp = np.full(n, temp0)
    else:
        from scipy.signal import lfilter

        # T_k = alpha T_{k-1} + (1 - alpha) T_set,k  (exact for a piecewise-constant set-point)
        temp, _ = lfilter([1.0 - alpha], [1.0, -alpha], sp_arr, zi=[alpha * temp0])
        temp = np.asarray(temp, dtype=np.float64)

    # sensor parameters at the current temperature
    dt_c: Array | None = None
    state: Array | None = None
    if opts.thermal and truth.thermal:
        dt_c = temp - truth.t_ref_c
        if np.ptp(temp) > 0:
            state = _play(temp, t_true, truth.hysteresis_span_c)
        if not np.any(dt_c) and state is None:
            dt_c = None
    p_acc = _params_rows(
        truth.acc_params, truth.acc_tc1, truth.acc_tc2, dt_c, truth.acc_hyst, state, slice(3, 6)
    )
    p_gyr = _params_rows(
        truth.gyr_params, truth.gyr_tc1, truth.gyr_tc2, dt_c, truth.gyr_hyst, state, slice(6, 9)
    )
    w_in = w_p
    if opts.g_sensitivity:
        g_mat = np.asarray(truth.gyr_g_sens).reshape(3, 3)
        w_in = w_p + (f_p / G0) @ g_mat.T
    f_o = _acc_inverse_rows(p_acc, f_p)  # Eq. (14) inverted
    w_o = _gyr_inverse_rows(p_gyr, w_in)  # Eq. (15) inverted
    if opts.noise:
        order = opts.noise_filter_order
        f_o = f_o + _band_noise(
            rng_acc, n, truth.acc_noise_density, truth.acc_bandwidth_hz, fs, order
        )
        w_o = w_o + _band_noise(
            rng_gyr, n, truth.gyr_noise_density, truth.gyr_bandwidth_hz, fs, order
        )
        for sensor, level, tau_s, walk in (
            (
                "acc",
                truth.acc_bias_instability,
                truth.acc_bias_instability_tau_s,
                truth.acc_random_walk,
            ),
            (
                "gyr",
                truth.gyr_bias_instability,
                truth.gyr_bias_instability_tau_s,
                truth.gyr_random_walk,
            ),
        ):
            i_bi, i_rw = DRIFT_STREAMS[sensor]
            drift = _drift_noise(
                (_child(seq, i_bi), _child(seq, i_rw)),
                n,
                fs,
                bias_instability=level,
                tau_s=tau_s,
                random_walk=walk,
            )
            if drift is None:
                continue
            if sensor == "acc":
                f_o = f_o + drift
            else:
                w_o = w_o + drift
    acc_raw = np.asarray(truth.acc_sf)[None, :] * f_o / G0 + np.asarray(truth.acc_braw)  # Eq. (9)
    gyr_raw = np.asarray(truth.gyr_sf)[None, :] * w_o + np.asarray(truth.gyr_braw)  # Eq. (16)
    temp_meas = temp.copy()
    if opts.noise and truth.temp_noise_c > 0:
        temp_meas = temp_meas + rng_temp.standard_normal(n) * truth.temp_noise_c
    if opts.quantise:
        if truth.acc_quant > 0:
            acc_raw = np.round(acc_raw / truth.acc_quant) * truth.acc_quant
        if truth.gyr_quant > 0:
            gyr_raw = np.round(gyr_raw / truth.gyr_quant) * truth.gyr_quant
        if truth.temp_quant_c > 0:
            temp_meas = np.round(temp_meas / truth.temp_quant_c) * truth.temp_quant_c
    if opts.clip:
        acc_raw = np.clip(acc_raw, *truth.acc_rails)
        gyr_raw = np.clip(gyr_raw, *truth.gyr_rails)

    # timing: jitter on the recorded stamps, dropped samples
    t_rec = t_true
    if opts.jitter_s > 0:
        jit = np.clip(rng_time.standard_normal(n) * opts.jitter_s, -0.4 / fs, 0.4 / fs)
        t_rec = t_true + jit
    keep = np.ones(n, dtype=bool)
    if opts.drop_fraction > 0:
        keep = rng_time.random(n) >= opts.drop_fraction
        keep[0] = True
    step_of_piece = np.array([p.step for p in pieces], dtype=np.int64)
    step_col = step_of_piece[idx][keep]
    samples = pl.DataFrame(
        {
            "t": t_rec[keep],
            "acc_x": acc_raw[keep, 0],
            "acc_y": acc_raw[keep, 1],
            "acc_z": acc_raw[keep, 2],
            "gyr_x": gyr_raw[keep, 0],
            "gyr_y": gyr_raw[keep, 1],
            "gyr_z": gyr_raw[keep, 2],
            "temp_c": temp_meas[keep],
            "step": step_col,
        },
        schema={
            "t": pl.Float64(),
            **{c: pl.Float64() for c in ("acc_x", "acc_y", "acc_z", "gyr_x", "gyr_y", "gyr_z")},
            "temp_c": pl.Float64(),
            "step": pl.Int64(),
        },
    ).with_columns(
        pl.when(pl.col("step") >= 0).then(pl.col("step")).otherwise(None).cast(pl.Int32())
    )
    segments = _segment_table(
        protocol, step_truths, pieces, step_col, temp[keep], sp_arr[keep], opts.gravity_m_s2
    )
    meta = SessionMeta(
        unit=truth.unit,
        session=session,
        date=opts.date,
        sensor_model=truth.sensor_model,
        raw_units={"acc": truth.acc_raw_unit, "gyr": truth.gyr_raw_unit, "temp": "degC"},
        sample_rate_hz=fs,
        protocol=protocol.name,
        temperature_setpoint_c=None if temperature_c is None else float(temperature_c),
        operator="strapcal.sim",
        notes=f"simulated: preset {truth.preset}, seed {int(seed)}",
    )
    truth_doc: dict[str, Any] = {
        "format": 1,
        "unit": truth.to_dict(),
        "session": session,
        "seed": int(seed),
        "protocol": {"name": protocol.name, "version": protocol.version},
        "sample_rate_hz": fs,
        "temperature_c": None if temperature_c is None else float(temperature_c),
        "options": opts.to_dict(),
        "n_samples": int(keep.sum()),
        "duration_s": float(total),
    }
    return SimSession(
        samples=samples, segments=segments, meta=meta, truth=truth_doc, unit_truth=truth
    )


def _segment_table(
    protocol: Protocol,
    step_truths: list[_StepTruth],
    pieces: list[_Piece],
    step_col: NDArray[np.int64],
    temp: Array,
    setpoint: Array,
    g: float,
) -> pl.DataFrame:
    # contiguous runs of each step index in the kept samples
    n = step_col.shape[0]
    change = np.flatnonzero(np.diff(step_col)) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [n]])
    run_step = step_col[starts]
    bounds: dict[int, tuple[int, int]] = {}
    for s, a, b in zip(run_step.tolist(), starts.tolist(), ends.tolist(), strict=True):
        if s >= 0:
            bounds[s] = (a, b)
    cum_t = np.concatenate([[0.0], np.cumsum(temp)])
    cum_sp = np.concatenate([[0.0], np.cumsum(setpoint)])
    rows: dict[str, list[Any]] = {k: [] for k in SEGMENT_TRUTH}
    for i, (step, st) in enumerate(zip(protocol.steps, step_truths, strict=True)):
        a, b = bounds.get(i, (0, 0))
        if st.pieces:
            first, last = pieces[st.pieces[0]], pieces[st.pieces[-1]]
            t0, t1 = first.t0, last.t0 + last.dur
            g0 = g * (first.r0.T @ _E_Z)
            g1 = g * (last.end_attitude().T @ _E_Z)
        else:
            t0 = t1 = float("nan")
            g0 = g1 = np.full(3, np.nan)
        rate = np.zeros(3)
        axis: list[float | None] = [None, None, None]
        if st.axis is not None:
            axis = [float(v) for v in st.axis]
            if step.kind == "rate":
                rate = st.axis * st.rate_dps
            elif t1 > t0:
                rate = st.axis * st.angle_deg / (t1 - t0)
        rows["step"].append(i)
        rows["kind"].append(step.kind)
        rows["label"].append(step.label)
        rows["i_start"].append(a)
        rows["i_end"].append(b)
        rows["n"].append(b - a)
        rows["t_start"].append(t0)
        rows["t_end"].append(t1)
        for k, ax in enumerate("xyz"):
            rows[f"grav_{ax}"].append(float(g0[k]))
            rows[f"grav_end_{ax}"].append(float(g1[k]))
            rows[f"rate_{ax}"].append(float(rate[k]))
            rows[f"axis_{ax}"].append(axis[k])
        rows["angle_deg"].append(float(st.angle_deg))
        rows["mount"].append(st.mount)
        rows["mount_error_deg"].append(st.mount_error_deg)
        rows["temp_c"].append(float((cum_t[b] - cum_t[a]) / (b - a)) if b > a else None)
        rows["temp_setpoint_c"].append(float((cum_sp[b] - cum_sp[a]) / (b - a)) if b > a else None)
    return pl.DataFrame(rows, schema=SEGMENT_TRUTH)
