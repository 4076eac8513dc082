"""Parameters of the report stages: pass/fail limits, title and provenance.

A limit set to ``None`` is not checked. Every value is validated once, when the params object is
built (from ``pipeline.yaml`` or in code), with a one-line :class:`~strapcal.errors.ConfigError`
naming the field and the value.

Example
-------
>>> p = ReportParams(limits={"max_abs_bias_acc": 0.2}, title="Bench unit")
>>> p.limits.max_abs_bias_acc
0.2
>>> p.limits.max_abs_bias_gyr
5.0
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from strapcal.errors import ConfigError

__all__ = ["Limits", "ReportParams"]


@dataclass(frozen=True)
class Limits:
    """Pass/fail limits of a calibration certificate (``None`` = not checked).

    Attributes
    ----------
    max_abs_bias_acc
        Largest accepted ``|b_x|, |b_y|, |b_z|`` of the accelerometer triad fit [m/s^2].
    max_abs_bias_gyr
        Largest accepted gyro triad bias [deg/s].
    max_abs_misalignment_rad
        Largest accepted misalignment angle (``theta_*``, ``phi_*``) [rad].
    max_abs_scale_error
        Largest accepted ``|dS_*|`` of either triad [1].
    max_residual_rms_acc
        Largest accepted RMS of the accelerometer norm residuals after calibration [m/s^2].
    max_residual_rms_gyr
        Largest accepted RMS of the gyro norm residuals after calibration [deg/s].
    max_nonlinearity_pct_fs
        Largest accepted per-axis nonlinearity (``nonlinearity_pct_fs_*``) [% of full scale].
    min_r2
        Smallest accepted coefficient of determination ``R2_*`` of the per-axis fits.
    """

    max_abs_bias_acc: float | None = 1.0
    max_abs_bias_gyr: float | None = 5.0
    max_abs_misalignment_rad: float | None = 0.05
    max_abs_scale_error: float | None = 0.05
    max_residual_rms_acc: float | None = 0.05
    max_residual_rms_gyr: float | None = 0.5
    max_nonlinearity_pct_fs: float | None = 0.5
    min_r2: float | None = None

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ConfigError(
                    f"report limits.{f.name}: {v!r} is not a finite number (give a number or null)"
                )
            if v < 0:
                raise ConfigError(f"report limits.{f.name}: {v!r} is negative (limits are >= 0)")
            object.__setattr__(self, f.name, float(v))

    @classmethod
    def from_mapping(cls, value: Mapping[str, Any]) -> Limits:
        """Build from a mapping (``pipeline.yaml``), naming any unknown key."""
        known = {f.name for f in fields(cls)}
        for key in value:
            if key not in known:
                raise ConfigError(
                    f"report limits: unknown limit {key!r} (known: {', '.join(sorted(known))})"
                )
        return cls(**dict(value))


def _str_pairs(value: Any, *, name: str) -> tuple[tuple[str, str], ...]:
    items = value.items() if isinstance(value, Mapping) else value
    try:
        pairs = tuple((str(k), str(v)) for k, v in items)
    except (TypeError, ValueError):
        raise ConfigError(
            f"report params.{name}: {value!r} is not a mapping of names to strings"
        ) from None
    return tuple(sorted(pairs))


@dataclass(frozen=True)
class ReportParams:
    """Parameters of ``report.unit`` and ``report.fleet``.

    Attributes
    ----------
    limits
        :class:`Limits` (a mapping is accepted and validated).
    title
        Title printed on every report.
    method
        The coefficient method whose values are certified (limits apply to it).
    required_inputs
        Input roles without which a unit is marked FAIL (missing or empty).
    lock_hash
        sha256 of a ``pipeline.lock`` to print in the provenance (for a certificate rendered
        after a run). Within a run the lock is written after the reports, so the certificate
        prints instead its own pipeline.lock entry and cache key (``instance``, ``key``, filled
        by the report stage from the engine's provenance), which pin code, params, inputs and
        library versions.
    versions
        Extra ``name -> version`` pairs to print (e.g. given by the engine); strapcal and the
        numerical libraries are always listed.
    allan_min_samples
        Fewest samples of a static segment for an Allan deviation.
    timeline_points
        Number of min/max bins of the decimated recording timeline per session.
    outlier_z
        Robust z-score above which the fleet report flags a coefficient.
    """

    limits: Limits = field(default_factory=Limits)
    title: str = "IMU calibration certificate"
    method: str = "triad_lm"
    required_inputs: tuple[str, ...] = ("axis_coefficients", "acc_coefficients", "gyr_coefficients")
    lock_hash: str | None = None
    instance: str = ""
    key: str = ""
    versions: tuple[tuple[str, str], ...] = ()
    allan_min_samples: int = 512
    timeline_points: int = 400
    outlier_z: float = 3.5

    def __post_init__(self) -> None:
        # Normalise mapping/list forms from pipeline.yaml into the frozen value types.
        if isinstance(self.limits, Mapping):
            object.__setattr__(self, "limits", Limits.from_mapping(self.limits))
        elif not isinstance(self.limits, Limits):
            raise ConfigError(f"report params.limits: {self.limits!r} is not a mapping of limits")
        if not isinstance(self.title, str):
            raise ConfigError(f"report params.title: {self.title!r} is not a string")
        if not isinstance(self.method, str) or not self.method:
            raise ConfigError(f"report params.method: {self.method!r} is not a method name")
        if isinstance(self.required_inputs, str) or not all(
            isinstance(r, str) for r in self.required_inputs
        ):
            raise ConfigError(
                f"report params.required_inputs: {self.required_inputs!r} is not a list of roles"
            )
        object.__setattr__(self, "required_inputs", tuple(self.required_inputs))
        if self.lock_hash is not None and not isinstance(self.lock_hash, str):
            raise ConfigError(f"report params.lock_hash: {self.lock_hash!r} is not a string")
        object.__setattr__(self, "versions", _str_pairs(self.versions, name="versions"))
        for name, lo in (("allan_min_samples", 16), ("timeline_points", 10)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ConfigError(f"report params.{name}: {v!r} must be an integer >= {lo}")
        z = self.outlier_z
        if isinstance(z, bool) or not isinstance(z, int | float) or not z > 0:
            raise ConfigError(f"report params.outlier_z: {z!r} must be a positive number")
