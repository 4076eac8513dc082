"""Protocols: the commanded schedule of a calibration recording, as data.

A protocol is an ordered list of steps. Each step is one of

``static``
    The unit is held still. ``gravity`` is the commanded direction of the specific force that an
    ideal accelerometer triad reads at rest, in the platform frame, as a unit vector (``+z up`` is
    ``(0, 0, 1)``: an ideal z accelerometer reads +1 g). ``None`` means unknown (hand-held poses).
``rate``
    The unit turns at a constant commanded rate on a rate table. ``rate_axis`` is the spin axis
    (unit vector, platform frame), ``rate_dps`` the signed rate in deg/s about it. ``gravity`` is
    the (constant) gravity direction during the spin where known, e.g. the spin axis is vertical.
``rotation``
    The unit is turned by hand or by a table through ``angle_deg`` about ``rate_axis`` (platform
    frame), between two static steps (Ferraris / hand-held protocols).

Durations are nominal (seconds). ``temperature_c`` is an optional chamber set-point.

A protocol whose option ``free_poses`` is true is a *free* hand-held schedule: an initial rest,
then any number of poses joined by free rotations. Its steps are a nominal schedule (what the
simulator records and the prompts show); detection takes every pose the recording has
(:mod:`strapcal.protocols.loader` validates the shape, :mod:`strapcal.segment.detect` matches it).
``version`` is the protocol document's own version, bumped when its meaning changes.

Declared tolerances
-------------------
A closed-form fit assumes its geometry exactly: each pose's gravity direction, each turn's axis
and angle, each commanded rate. The option ``tolerances`` declares how well the schedule holds
them (standard deviations; :class:`Tolerances`), and they enter the fits' covariance as model
error (:mod:`strapcal.fit.uncertainty`)::

    options: {tolerances: {pose_deg: 0.5, turn_deg: 2.0, rate_fraction: 1.0e-4}}

``pose_deg``
    Rms total angle of a pose's orientation error (the direction of gravity in the unit, and the
    axis of a turn made from a pose), degrees; the simulator's ``mount_error_deg`` is the same
    quantity. Each of the two tilts that move the gravity direction has ``pose_deg / sqrt(3)``.
``turn_deg``
    Standard deviation of a known hand turn's angle error, degrees.
``rate_fraction``
    Relative standard deviation of a commanded rate (a rate table's rate accuracy).

A tolerance not declared is 0: the geometry is then taken as exact.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

__all__ = ["TOLERANCE_KEYS", "Protocol", "Step", "StepKind", "Tolerances"]

#: The keys of the ``tolerances`` option (see the module docstring).
TOLERANCE_KEYS = ("pose_deg", "turn_deg", "rate_fraction")

StepKind = Literal["static", "rate", "rotation"]

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Step:
    """One commanded step of a protocol (see module docstring)."""

    kind: StepKind
    duration_s: float
    label: str = ""
    gravity: Vec3 | None = None
    rate_axis: Vec3 | None = None
    rate_dps: float | None = None
    angle_deg: float | None = None
    temperature_c: float | None = None
    prompt: str = ""

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form, fields with value ``None`` or ``""`` omitted."""
        out: dict[str, Any] = {"kind": self.kind, "duration_s": self.duration_s}
        for key in (
            "label",
            "gravity",
            "rate_axis",
            "rate_dps",
            "angle_deg",
            "temperature_c",
            "prompt",
        ):
            value = getattr(self, key)
            if value is None or value == "":
                continue
            out[key] = list(value) if isinstance(value, tuple) else value
        return out


@dataclass(frozen=True, slots=True)
class Tolerances:
    """Declared accuracy of a schedule's assumed geometry (see the module docstring)."""

    pose_deg: float = 0.0
    turn_deg: float = 0.0
    rate_fraction: float = 0.0

    def describe(self) -> str:
        """One line for notes and certificates."""
        return (
            f"declared tolerances: pose {self.pose_deg:g} deg rms, turn {self.turn_deg:g} deg, "
            f"rate {self.rate_fraction:g} (fraction)"
        )


@dataclass(frozen=True, slots=True)
class Protocol:
    """A named, versioned calibration schedule (see module docstring)."""

    name: str
    version: int
    description: str
    steps: tuple[Step, ...]
    sensor: Literal["acc", "gyr", "both"] = "both"
    #: free-form extra settings of the protocol (e.g. minimum static time for hand-held recordings)
    options: dict[str, Any] = field(default_factory=dict)

    @property
    def free_poses(self) -> bool:
        """True for a free hand-held schedule (option ``free_poses``): any number of poses."""
        return self.options.get("free_poses") is True

    @property
    def tolerances(self) -> Tolerances:
        """The declared :class:`Tolerances` (option ``tolerances``; 0 where not declared)."""
        raw = self.options.get("tolerances") or {}
        return Tolerances(**{k: float(raw[k]) for k in TOLERANCE_KEYS if k in raw})

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form (used for canonical hashing and for embedding in session tables)."""
        return {
            "name": self.name,
            "version": self.version,
            "description": self.description,
            "sensor": self.sensor,
            "options": dict(sorted(self.options.items())),
            "steps": [s.to_dict() for s in self.steps],
        }
