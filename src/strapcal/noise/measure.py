"""The noise of a recording's static data: which samples, in SI units, and the terms per axis.

Shared by ``strapcal noise`` and the ``noise.allan`` stage, so both pick the same samples and
give the same numbers for the same recording.

- :func:`rest_choice` picks the static data: the whole record (a noise recording, protocol
  ``allan_static``), or the longest static segment a segment detection found in it (the initial
  rest of a calibration session). Segments rejected as ``moving`` or ``saturated`` never count;
  ``too_short``, ``unmatched`` and ``duplicate`` ones are still the unit at rest.
- :func:`si_channels` converts raw samples with the session's conversion
  (:class:`strapcal.calibration.conversion.Conversion`, as every fit does) to m/s^2 and rad/s,
  the units of the noise model (:mod:`strapcal.noise.model`).
- :func:`measure` fits the terms of each axis (:func:`strapcal.noise.terms.noise_terms`) and
  combines them into a :class:`~strapcal.noise.model.NoiseModel`
  (:func:`~strapcal.noise.model.noise_model_from_terms`); :func:`term_rows` lays them out one
  row per sensor, axis and term, the table the command prints and the stage writes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import polars as pl
from numpy.typing import NDArray

from strapcal.calibration.conversion import Conversion
from strapcal.errors import FitError
from strapcal.noise.allan import MIN_SAMPLES
from strapcal.noise.model import SENSORS, TERMS, UNITS, NoiseModel, noise_model_from_terms
from strapcal.noise.terms import NoiseTerms, noise_terms
from strapcal.schemas import ACC, AXES, GYR

__all__ = [
    "CONFLICT_FACTOR",
    "MOTION_GAP_S",
    "NOISE_TERMS",
    "Measurement",
    "RestChoice",
    "longest_rest",
    "measure",
    "motions",
    "rest_choice",
    "si_channels",
    "term_rows",
    "white_noise_conflicts",
]

#: A declared white noise density this many times above or below the measured one is a warning.
CONFLICT_FACTOR = 3.0

Array = NDArray[np.float64]

_WHAT = {"acc": "accelerometer", "gyr": "gyro"}

#: Rejection reasons of a static segment that still hold the unit at rest.
_STILL_REASONS = ("too_short", "unmatched", "duplicate")

#: Longest span of a "static" recording that no still segment may cover, s: the detection trims
#: margins and its window at each end of a segment, a knock or a slew is longer.
MOTION_GAP_S = 1.0

#: Columns of the table of terms (:func:`term_rows`, the ``noise.allan`` stage's output).
NOISE_TERMS: dict[str, pl.DataType] = {
    "unit": pl.String(),
    "session": pl.String(),
    "sensor": pl.String(),  # acc | gyr
    "axis": pl.String(),  # x | y | z | triad (the combined value of the noise model)
    "term": pl.String(),  # noise_density | bias_instability | bias_instability_tau_s | random_walk
    "value": pl.Float64(),  # null: not resolved by the record (see note)
    "se": pl.Float64(),
    "uom": pl.String(),  # SI, gyro in rad/s (strapcal.noise.model.UNITS)
    "note": pl.String(),  # why a term is not resolved, and the record it would need
    "source": pl.String(),  # which data: "whole recording" or "longest rest (...)"
    "t_start": pl.Float64(),  # the data used, s
    "t_end": pl.Float64(),
    "n": pl.Int64(),
}


@dataclass(frozen=True)
class RestChoice:
    """The static samples a noise estimate uses: sample indices ``[i_start, i_end)`` of the
    session (sorted by time), their times, and how they were chosen (``source``)."""

    i_start: int
    i_end: int
    t_start: float
    t_end: float
    source: str

    @property
    def n(self) -> int:
        """Number of samples."""
        return self.i_end - self.i_start


def longest_rest(segments: pl.DataFrame) -> pl.DataFrame:
    """The longest static segment (one row, or none) of ``segments`` that holds the unit still:
    accepted, or rejected only as too short, unmatched or duplicate (ties: the earliest)."""
    rows = _still(segments)
    if rows.height == 0:
        return rows
    return rows.sort(["n", "t_start"], descending=[True, False]).head(1)


def _still(segments: pl.DataFrame) -> pl.DataFrame:
    return segments.filter(
        (pl.col("kind") == "static")
        & (pl.col("rejected").is_null() | pl.col("rejected").is_in(list(_STILL_REASONS)))
    ).sort("t_start")


def motions(segments: pl.DataFrame, t: Array, *, gap_s: float = MOTION_GAP_S) -> list[str]:
    """Where a recording with sample times ``t`` is not still, one short text each (empty for a
    static record): a static segment rejected as ``moving`` or ``saturated``, and every span of
    more than ``gap_s`` seconds (at the ends too) that no still segment covers (the still ones
    of :func:`longest_rest`). A shorter break is the detection's flicker on noise (a moving
    variance over a few samples now and then above its threshold), not a motion: a turn, a
    rate plateau or the unit being put down takes longer."""
    bad = segments.filter(
        (pl.col("kind") == "static")
        & pl.col("rejected").is_not_null()
        & ~pl.col("rejected").is_in(list(_STILL_REASONS))
    )
    out = [
        f"a static segment at t = {r['t_start']:.4g} s rejected as {r['rejected']}"
        for r in bad.sort("t_start").iter_rows(named=True)
    ]
    edges = [float(t[0])]
    for r in _still(segments).iter_rows(named=True):
        edges += [float(r["t_start"]), float(r["t_end"])]
    edges.append(float(t[-1]))
    for a, b in zip(edges[0::2], edges[1::2], strict=True):
        if b - a > gap_s:
            out.append(f"{b - a:.3g} s without a still segment from t = {a:.4g} s")
    return out


def rest_choice(t: Array, segments: pl.DataFrame, *, whole: bool, what: str) -> RestChoice:
    """The static data of a recording with sample times ``t`` (module docstring).

    ``whole``: every sample, after checking that ``segments`` (a detection over the record)
    shows no motion (:func:`motions`); else the longest still segment of ``segments``.

    Raises
    ------
    FitError
        ``whole`` and the record moves (the message names the first motion and how long the
        longest rest is), or no still segment.
    """
    n = int(t.size)
    rest = longest_rest(segments)
    span = ""
    if rest.height:
        r = rest.row(0, named=True)
        span = f"{float(r['t_end']) - float(r['t_start']):.4g} s"
    if whole:
        moved = motions(segments, t)
        if moved:
            hint = f" (its longest rest is {span} from t = {r['t_start']:.4g} s)" if span else ""
            raise FitError(
                f"{what}: not one static record ({len(moved)} motion(s), the first {moved[0]}); "
                f"give --longest-rest to use its longest still part{hint}, or record the unit "
                "untouched (protocol allan_static)"
            )
        return RestChoice(0, n, float(t[0]), float(t[-1]), "whole recording")
    if not span:
        raise FitError(
            f"{what}: no static segment detected, so there is no rest to measure the noise on; "
            "record the unit still (protocol allan_static, or an initial rest)"
        )
    label = "" if r.get("step") is None else f", step {r['step']}"
    return RestChoice(
        int(r["i_start"]),
        int(r["i_end"]),
        float(r["t_start"]),
        float(r["t_end"]),
        f"longest rest ({span}{label})",
    )


def si_channels(
    samples: pl.DataFrame, conversions: Mapping[str, Conversion | None], *, what: str
) -> dict[str, Array]:
    """``{"acc": (n, 3) m/s^2, "gyr": (n, 3) rad/s}`` of the samples, through each sensor's
    conversion.

    Raises
    ------
    FitError
        A sensor has no conversion (raw counts of a sensor without a sensor model: the scale
        is unknown, so no SI noise can be stated).
    """
    out: dict[str, Array] = {}
    for sensor, cols in (("acc", ACC), ("gyr", GYR)):
        conv = conversions.get(sensor)
        if conv is None:
            raise FitError(
                f"{what}: the {sensor} readings are raw counts of an undeclared sensor, so their "
                "scale and the noise in SI units are unknown; give --sensor-model (a shipped "
                "name or a sensor-model YAML file)"
            )
        raw = samples.select(list(cols)).to_numpy().astype(np.float64)
        phys = conv.to_physical(raw)
        out[sensor] = phys * (math.pi / 180.0) if sensor == "gyr" else phys
    return out


@dataclass(frozen=True)
class Measurement:
    """The terms of each axis (``terms[sensor][axis index]``), the noise model they make and
    the data they came from."""

    terms: dict[str, list[NoiseTerms]]
    model: NoiseModel
    rest: RestChoice
    rate_hz: float


def measure(
    channels: Mapping[str, Array], rate_hz: float, rest: RestChoice, *, what: str
) -> Measurement:
    """Fit the noise terms of every axis of ``channels`` over ``rest`` (module docstring).

    Raises
    ------
    FitError
        Fewer than :data:`strapcal.noise.allan.MIN_SAMPLES` samples, or a non-finite rate.
    """
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise FitError(f"{what}: no sample rate; give --sample-rate HZ")
    if rest.n < MIN_SAMPLES:
        raise FitError(
            f"{what}: {rest.n} static samples ({rest.source}); an Allan deviation needs at "
            f"least {MIN_SAMPLES}, and the white noise alone about {math.ceil(100 / rate_hz)} s "
            "of rest; record longer"
        )
    terms: dict[str, list[NoiseTerms]] = {}
    for sensor in SENSORS:
        data = channels[sensor][rest.i_start : rest.i_end]
        terms[sensor] = [noise_terms(data[:, k], rate_hz) for k in range(3)]
    model = noise_model_from_terms(
        terms["acc"],
        terms["gyr"],
        description=f"measured by strapcal from the {rest.source}",
        what=f"{what} ({rest.source})",
    )
    return Measurement(terms=terms, model=model, rest=rest, rate_hz=float(rate_hz))


def term_rows(m: Measurement, *, unit: str = "", session: str = "") -> list[dict[str, Any]]:
    """One row per sensor, axis and term (:data:`NOISE_TERMS`), then the triad value of each
    term the noise model gives (axis ``triad``)."""
    base = {
        "unit": unit,
        "session": session,
        "source": m.rest.source,
        "t_start": m.rest.t_start,
        "t_end": m.rest.t_end,
        "n": m.rest.n,
    }
    rows: list[dict[str, Any]] = []
    for sensor in SENSORS:
        noise = m.model.sensor(sensor)  # type: ignore[arg-type]
        for term in TERMS:
            uom = UNITS[sensor][term]  # type: ignore[index]
            for k, axis in enumerate(AXES):
                t = getattr(m.terms[sensor][k], term)
                rows.append(
                    {
                        **base,
                        "sensor": sensor,
                        "axis": axis,
                        "term": term,
                        "value": t.value,
                        "se": t.se,
                        "uom": uom,
                        "note": t.note,
                    }
                )
            value = noise.value(term)
            rows.append(
                {
                    **base,
                    "sensor": sensor,
                    "axis": "triad",
                    "term": term,
                    "value": value,
                    "se": noise.se(term),
                    "uom": uom,
                    "note": ""
                    if value is not None
                    else "not given for the triad: an axis does not resolve it",
                }
            )
    return rows


def white_noise_conflicts(
    declared: NoiseModel | None,
    measured: NoiseModel,
    *,
    declared_as: str = "the sensor model's",
    factor: float = CONFLICT_FACTOR,
) -> list[str]:
    """One warning per sensor whose declared white noise density (a datasheet, a noise file)
    the measured one contradicts by more than ``factor`` either way, naming both numbers."""
    out: list[str] = []
    if declared is None:
        return out
    for sensor in SENSORS:
        d = declared.sensor(sensor).value("noise_density")
        m = measured.sensor(sensor).value("noise_density")
        if d is None or m is None or d <= 0 or m <= 0:
            continue
        ratio = m / d
        if not 1.0 / factor <= ratio <= factor:
            unit = UNITS[sensor]["noise_density"]
            out.append(
                f"the {_WHAT[sensor]} white noise density measured, {m:.3g} {unit}, is "
                f"{ratio:.3g} times {declared_as} {d:.3g}: check the declared value (its "
                "units?) and that the recording is still"
            )
    return out
