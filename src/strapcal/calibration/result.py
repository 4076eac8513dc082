"""One result type for every triad method.

:class:`SensorResult` is what the iterated and one-step triad fits (Eq. 14/15), the Ferraris
closed form and the hand-held joint fit hand to the layers above them (stages, the one-shot
command, calibration files, reports): the coefficients with standard errors and units, which of
them the recording determines, the covariance of the estimated ones, a residual summary, the
convergence state, notes, and the per-axis :class:`~strapcal.calibration.conversion.Conversion`
the parameters are perturbations of.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import polars as pl
from numpy.typing import NDArray

from strapcal.calibration.conversion import Conversion, Sensor
from strapcal.models import ACC_PARAMS, ACC_UOM, GYR_PARAMS, GYR_UOM
from strapcal.schemas import COEFFICIENTS

__all__ = [
    "CONVERSIONS",
    "COVARIANCE",
    "Residuals",
    "SensorResult",
    "conversion_from_row",
    "finite_or_none",
    "result_from_coefficients",
]

Array = NDArray[np.float64]

#: Covariance of the estimated parameters of a fit, long format (one row per matrix entry): what
#: a downstream fit needs beyond the standard errors of COEFFICIENTS (the gyro triad's gravity
#: reference, for one).
COVARIANCE: dict[str, pl.DataType] = {
    "unit": pl.String(),
    "session": pl.String(),
    "sensor": pl.String(),
    "method": pl.String(),
    "row": pl.String(),
    "col": pl.String(),
    "value": pl.Float64(),
}

#: The per-axis conversion each fit's parameters perturb, one row per (session, sensor, method):
#: what a calibration file needs beside the coefficients, above all where the conversion came
#: from the data (raw counts of an unknown sensor) and no session declares it.
CONVERSIONS: dict[str, pl.DataType] = {
    "unit": pl.String(),
    "session": pl.String(),
    "sensor": pl.String(),
    "method": pl.String(),
    **{f"offset_{a}": pl.Float64() for a in "xyz"},
    **{f"scale_{a}": pl.Float64() for a in "xyz"},
    "raw_unit": pl.String(),
    "source": pl.String(),
}


def conversion_from_row(row: dict[str, Any]) -> Conversion:
    """The :class:`Conversion` of one :data:`CONVERSIONS` row."""
    sensor = str(row["sensor"])
    return Conversion.of(
        "acc" if sensor == "acc" else "gyr",
        offset=[row[f"offset_{a}"] for a in "xyz"],
        scale=[row[f"scale_{a}"] for a in "xyz"],
        raw_unit=str(row["raw_unit"]),
        source=str(row["source"]),
    )


def finite_or_none(x: Any) -> float | None:
    """``float(x)`` when finite, else ``None`` (JSON and Parquet nulls)."""
    if x is None:
        return None
    v = float(x)
    return v if math.isfinite(v) else None


@dataclass(frozen=True)
class Residuals:
    """Residual summary of one fit.

    ``kind`` says what the residual is: ``norm`` (|calibrated| - reference, m/s^2 or deg/s),
    ``vector``, ``gravity_direction_deg`` (hand-held: angle between the integrated and observed
    gravity direction) or ``rotation_angle_deg`` (Ferraris: integrated turn against the known one).
    ``rank``/``condition_number`` are of the whitened Jacobian (or the closed-form matrix).
    ``converged`` is ``None`` for a closed form or a single linearised step (not minimisers).
    """

    kind: str
    rms_before: float | None
    rms_after: float | None
    chi2_reduced: float | None
    rank: int
    condition_number: float | None
    n_iter: int
    converged: bool | None

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "rms_before": finite_or_none(self.rms_before),
            "rms_after": finite_or_none(self.rms_after),
            "chi2_reduced": finite_or_none(self.chi2_reduced),
            "rank": int(self.rank),
            "condition_number": finite_or_none(self.condition_number),
            "n_iter": int(self.n_iter),
            "converged": self.converged,
        }


@dataclass(frozen=True)
class SensorResult:
    """One triad's calibration by one method (see the module docstring).

    Attributes
    ----------
    sensor, method
        ``acc``/``gyr``; ``triad_lm``, ``paper_one_step``, ``ferraris``, ``handheld``, ...
    params, se, observable
        Keyed by :data:`strapcal.models.ACC_PARAMS` / ``GYR_PARAMS``; value and se ``None`` where
        the recording cannot determine the parameter.
    vector
        The full Eq. (14)/(15) parameter vector that corrects data (nominal 0 where undetermined).
    cov, cov_names
        Covariance of the estimated parameters and their names (empty when not available).
    conversion
        The per-axis conversion the parameters perturb.
    """

    sensor: Sensor
    method: str
    params: dict[str, float | None]
    se: dict[str, float | None]
    observable: dict[str, bool]
    vector: Array
    residuals: Residuals
    conversion: Conversion
    cov: Array = field(default_factory=lambda: np.zeros((0, 0)))
    cov_names: tuple[str, ...] = ()
    notes: tuple[str, ...] = ()
    temp_c: float | None = None

    @property
    def names(self) -> tuple[str, ...]:
        return ACC_PARAMS if self.sensor == "acc" else GYR_PARAMS

    @property
    def units(self) -> dict[str, str]:
        return ACC_UOM if self.sensor == "acc" else GYR_UOM

    @property
    def determined(self) -> bool:
        """Whether any parameter was determined (a gyro the recording cannot fix has none)."""
        return any(self.observable.values())

    def to_coefficients(self, *, unit: str, session: str) -> pl.DataFrame:
        """COEFFICIENTS rows, one per parameter."""
        names = self.names
        n = len(names)
        return pl.DataFrame(
            {
                "unit": [unit] * n,
                "session": [session] * n,
                "sensor": [self.sensor] * n,
                "method": [self.method] * n,
                "parameter": list(names),
                "value": [finite_or_none(self.params[p]) for p in names],
                "se": [finite_or_none(self.se[p]) for p in names],
                "uom": [self.units[p] for p in names],
                "observable": [bool(self.observable[p]) for p in names],
                "temp_c": [self.temp_c] * n,
            },
            schema=COEFFICIENTS,
        )

    def covariance_rows(self, *, unit: str, session: str) -> pl.DataFrame:
        """:data:`COVARIANCE` rows of ``cov`` (none when the fit has no covariance)."""
        names = self.cov_names
        k = len(names)
        return pl.DataFrame(
            {
                "unit": [unit] * (k * k),
                "session": [session] * (k * k),
                "sensor": [self.sensor] * (k * k),
                "method": [self.method] * (k * k),
                "row": [r for r in names for _ in names],
                "col": [c for _ in names for c in names],
                "value": np.asarray(self.cov, dtype=np.float64).reshape(-1).tolist(),
            },
            schema=COVARIANCE,
        )

    def conversion_rows(self, *, unit: str, session: str) -> pl.DataFrame:
        """The :data:`CONVERSIONS` row of this result."""
        c = self.conversion
        row: dict[str, Any] = {
            "unit": unit,
            "session": session,
            "sensor": self.sensor,
            "method": self.method,
            **{f"offset_{a}": c.offset[j] for j, a in enumerate("xyz")},
            **{f"scale_{a}": c.scale[j] for j, a in enumerate("xyz")},
            "raw_unit": c.raw_unit,
            "source": c.source,
        }
        return pl.DataFrame([row], schema=CONVERSIONS)

    def coefficient_dicts(self) -> list[dict[str, Any]]:
        """The coefficients as plain JSON rows."""
        return [
            {
                "sensor": self.sensor,
                "method": self.method,
                "parameter": p,
                "value": finite_or_none(self.params[p]),
                "se": finite_or_none(self.se[p]),
                "unit": self.units[p],
                "observable": bool(self.observable[p]),
            }
            for p in self.names
        ]

    def summary(self) -> dict[str, Any]:
        """Residuals, notes and the conversion as plain JSON."""
        return {
            **self.residuals.to_dict(),
            "notes": list(self.notes),
            "conversion": {
                "offset": list(self.conversion.offset),
                "scale": list(self.conversion.scale),
                "raw_unit": self.conversion.raw_unit,
                "source": self.conversion.source,
            },
        }


def result_from_coefficients(
    rows: pl.DataFrame,
    *,
    sensor: str,
    conversion: Conversion,
    covariance: pl.DataFrame | None = None,
) -> SensorResult:
    """The :class:`SensorResult` of one (session, sensor, method)'s COEFFICIENTS rows: values,
    standard errors and observability as the fit stated them, relative to ``conversion``.

    The covariance is that of the matching :data:`COVARIANCE` rows where ``covariance`` has them,
    else the diagonal of the stated standard errors (correlations dropped). The residual summary
    is not in those rows and is left empty.

    Raises
    ------
    FitError
        A parameter of the triad missing from ``rows``.
    """
    from strapcal.errors import FitError

    names = ACC_PARAMS if sensor == "acc" else GYR_PARAMS
    by = {r["parameter"]: r for r in rows.iter_rows(named=True)}
    missing = [n for n in names if n not in by]
    if missing:
        raise FitError(f"coefficients of {sensor}: parameter {missing[0]!r} missing")
    values = {n: by[n]["value"] for n in names}
    se = {n: by[n]["se"] for n in names}
    method = str(rows["method"][0])
    cov_names = tuple(n for n in names if se[n] is not None and se[n] > 0)
    cov = np.diag([float(se[n]) ** 2 for n in cov_names])
    if covariance is not None and covariance.height:
        c = covariance.filter(
            (pl.col("unit") == rows["unit"][0])
            & (pl.col("session") == rows["session"][0])
            & (pl.col("sensor") == sensor)
            & (pl.col("method") == method)
        )
        if c.height:
            cov_names = tuple(dict.fromkeys(c["row"].to_list()))
            k = len(cov_names)
            cov = c["value"].to_numpy().astype(np.float64).reshape(k, k)
    temps = [r["temp_c"] for r in by.values() if r["temp_c"] is not None]
    return SensorResult(
        sensor="acc" if sensor == "acc" else "gyr",
        method=method,
        params=values,
        se=se,
        observable={n: bool(by[n]["observable"]) for n in names},
        vector=np.array([values[n] or 0.0 for n in names], dtype=np.float64),
        residuals=Residuals("unknown", None, None, None, len(cov_names), None, 0, None),
        conversion=conversion,
        cov=cov,
        cov_names=cov_names,
        temp_c=float(temps[0]) if temps else None,
    )
