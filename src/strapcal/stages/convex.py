"""Stage ``fit.acc_convex``: constrained, robust and sparse accelerometer triad fits.

Methods (coefficient ``method`` names): ``box`` (bounds), ``huber`` (bounds + Huber loss against
outlier segments), ``l1`` (bounds + L1 penalty on the angles), all sequential convex programs
of :mod:`strapcal.fit.convex`, and ``ellipsoid_init`` (the global convex ellipsoid initialiser of
:mod:`strapcal.fit.ellipsoid` followed by the iterated ``triad_lm`` fit: no starting point
needed). The per-axis conversion is the one of ``fit.acc_triad`` (``fit.axis`` result, else the
nominal sensor conversion).

Outputs
-------
``coefficients``
    COEFFICIENTS rows per (session, method).
``constraints``
    :data:`strapcal.fit.convex.CONSTRAINTS`: every finite bound of each bounded fit and whether
    the solution sits on it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import polars as pl

from strapcal.calibration.site import Site
from strapcal.errors import ConfigError
from strapcal.fit.convex import CONSTRAINTS
from strapcal.models import ACC_PARAMS
from strapcal.pipeline.registry import StageContext, Table, stage
from strapcal.schemas import COEFFICIENTS
from strapcal.stages._common import (
    concat_or_empty,
    example_tables,
    mean_temp,
    optional_table,
    select_sessions,
    session_means,
)
from strapcal.stages._modules import COMMON_MODULES

__all__ = ["EXAMPLES", "AccConvexParams", "acc_convex"]

_METHODS = ("box", "huber", "l1", "ellipsoid_init")


@dataclass(frozen=True)
class AccConvexParams:
    """Params of ``fit.acc_convex``.

    Attributes
    ----------
    sessions
        Session ids or protocol names of the static-pose sessions.
    methods
        Any of ``box``, ``huber``, ``l1``, ``ellipsoid_init``.
    bounds
        ``{parameter: [lower, upper]}``; merged over :data:`DEFAULT_ACC_BOUNDS` when
        ``default_bounds`` is true.
    default_bounds
        Start from the documented physical limits of low-cost MEMS triads.
    huber_delta
        Huber threshold in standard errors of a segment norm.
    l1_weight
        Soft threshold of the angle penalty, in standard errors.
    g_local
        Local gravity [m/s^2] (default ``g0``).
    """

    sessions: tuple[str, ...] = ("eighteen_position",)
    methods: tuple[str, ...] = _METHODS
    bounds: dict[str, tuple[float, float]] = field(default_factory=dict)
    default_bounds: bool = True
    huber_delta: float = 2.0
    l1_weight: float = 2.0
    g_local: float | None = None

    def site(self) -> Site:
        """The calibration site (:class:`strapcal.calibration.Site`; ``g0`` unless given)."""
        return Site.declared(gravity=self.g_local, where="fit.acc_convex: params.g_local")

    def __post_init__(self) -> None:
        from strapcal.fit.convex import DEFAULT_ACC_BOUNDS, check_bounds

        self.site()
        if (
            isinstance(self.methods, str)
            or not self.methods
            or any(m not in _METHODS for m in self.methods)
        ):
            raise ConfigError(
                f"fit.acc_convex: params.methods must be a list from {_METHODS}, got {self.methods!r}"
            )
        object.__setattr__(self, "methods", tuple(self.methods))
        object.__setattr__(self, "sessions", tuple(self.sessions))
        merged = {**(DEFAULT_ACC_BOUNDS if self.default_bounds else {}), **dict(self.bounds)}
        check_bounds(merged, names=ACC_PARAMS)
        if not self.huber_delta > 0 or not self.l1_weight >= 0:
            raise ConfigError(
                "fit.acc_convex: params.huber_delta must be > 0 and params.l1_weight >= 0"
            )

    def resolved_bounds(self) -> dict[str, tuple[float, float]]:
        """The bounds the fits use."""
        from strapcal.fit.convex import DEFAULT_ACC_BOUNDS

        base = dict(DEFAULT_ACC_BOUNDS) if self.default_bounds else {}
        base.update({k: (float(v[0]), float(v[1])) for k, v in self.bounds.items()})
        return base


@stage(
    "fit.acc_convex",
    params=AccConvexParams,
    inputs=("segments", "sessions"),
    optional_inputs=("axis",),
    outputs={"coefficients": Table(COEFFICIENTS), "constraints": Table(CONSTRAINTS)},
    modules=(*COMMON_MODULES, "strapcal.fit.convex"),
)
def acc_convex(ctx: StageContext, params: AccConvexParams) -> dict[str, pl.DataFrame]:
    """Constrained / robust / sparse accelerometer triad fits and the convex initialiser."""
    from strapcal.fit.convex import fit_acc_convex
    from strapcal.fit.ellipsoid import fit_ellipsoid
    from strapcal.fit.triad import fit_acc_triad
    from strapcal.fit.uncertainty import norm_sigma

    unit = ctx.unit or ""
    segments = ctx.table("segments")
    axis_t = optional_table(ctx, "axis")
    bounds = params.resolved_bounds()
    coeffs: list[pl.DataFrame] = []
    cons: list[pl.DataFrame] = []
    for row in select_sessions(ctx.table("sessions"), params.sessions, unit=unit):
        session = row["session"]
        seg, acc = session_means("fit.acc_convex", segments, row, sensor="acc", axis=axis_t)
        f_o, sigma3 = acc.value, acc.sigma  # Eq. (10)
        sig_n = norm_sigma(f_o, sigma3)  # se of each norm
        temp_c = mean_temp(seg)
        fixed: tuple[str, ...] = ()
        for method in params.methods:
            if method == "ellipsoid_init":
                ell = fit_ellipsoid(x=acc.raw, radius=params.site().gravity)
                start = ell.start(
                    offset=acc.conversion.offset_array, scale=acc.conversion.scale_array
                )
                fit = fit_acc_triad(f_o, sigma=sigma3, g_local=params.site().gravity, p0=start.p0)
                coeffs.append(
                    fit.to_coefficients(unit=unit, session=session, temp_c=temp_c).with_columns(
                        pl.lit("ellipsoid_init").alias("method")
                    )
                )
                continue
            cfit = fit_acc_convex(
                f_o=f_o,
                g_local=params.site().gravity,
                sigma=sig_n,
                variant=method,  # type: ignore[arg-type]
                bounds=bounds,
                huber_delta=params.huber_delta,
                l1_weight=params.l1_weight,
                fixed=fixed,
            )
            coeffs.append(cfit.to_coefficients(unit=unit, session=session, temp_c=temp_c))
            cons.append(cfit.constraints_frame(unit=unit, session=session))
    return {
        "coefficients": concat_or_empty(coeffs, COEFFICIENTS),
        "constraints": concat_or_empty(cons, CONSTRAINTS),
    }


def _example() -> tuple[StageContext, Any]:
    segs, sessions = example_tables("static")
    ctx = StageContext(unit="imu-1", inputs={"segments": segs, "sessions": sessions})
    return ctx, AccConvexParams()


EXAMPLES = {"fit.acc_convex": _example}
