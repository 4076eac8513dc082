"""One recording file to a calibration: reader, segment detection, :func:`calibrate_session`.

:func:`calibrate_file` is what ``strapcal calibrate`` runs (and :func:`strapcal.api.calibrate_file`
exposes). It reads through the same readers as ``strapcal import``
(:func:`strapcal.ingest.recording.read_recording`), detects segments with the same rule as the
``segment.detect`` stage, and fits with the same functions as the fit stages.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
import polars as pl

from strapcal.calibration.conversion import ACC_SI, GYR_SI
from strapcal.calibration.core import (
    ROTATION_METHODS,
    TRIAD_METHODS,
    Nonlinearity,
    SessionCalibration,
    calibrate_session,
    session_conversions,
)
from strapcal.calibration.result import finite_or_none
from strapcal.calibration.site import Site
from strapcal.errors import ConfigError, FitError
from strapcal.protocols.model import Protocol
from strapcal.sensors import SensorModel

__all__ = [
    "FileCalibration",
    "calibrate_file",
    "detect_recording_segments",
    "parse_raw_units",
    "protocol_of",
]

#: Raw units accepted without a sensor model: the SI-like ones and ``counts`` (conversion from
#: the data).
RAW_UNITS = {"acc": (*ACC_SI, "counts"), "gyr": (*GYR_SI, "counts")}


def parse_raw_units(text: str | None) -> dict[str, str]:
    """``acc=UNIT,gyr=UNIT`` to ``{"acc": ..., "gyr": ...}`` (defaults ``m/s^2``, ``deg/s``)."""
    units = {"acc": "m/s^2", "gyr": "deg/s"}
    for part in (text or "").split(","):
        if not part.strip():
            continue
        key, _, val = part.partition("=")
        key, val = key.strip(), val.strip()
        if key not in units:
            raise ConfigError(f"--raw-units: unknown group {key!r}; use acc=UNIT,gyr=UNIT")
        if val not in RAW_UNITS[key]:
            raise ConfigError(
                f"--raw-units {key}={val}: without --sensor-model the raw unit must be one of "
                f"{', '.join(RAW_UNITS[key])}"
            )
        units[key] = val
    return units


def protocol_of(name: str) -> Protocol:
    """A shipped protocol by name, or a protocol YAML file."""
    from strapcal.protocols import loader

    p = Path(name)
    if p.suffix in (".yaml", ".yml") and p.is_file():
        return loader.read(p)
    return loader.get(name)


@dataclass(frozen=True)
class FileCalibration:
    """The calibration of one file: the fits, the segments (with ``_file``), the sample rate."""

    calibration: SessionCalibration
    segments: pl.DataFrame
    sample_rate_hz: float
    protocol: Protocol

    def document(self) -> dict[str, Any]:
        """The JSON document of ``strapcal calibrate --json``: ``coefficients``, ``segments``,
        ``residuals`` (per sensor and method), ``conversions`` and ``gyro``."""
        cal = self.calibration
        coefficients: list[dict[str, Any]] = []
        residuals: dict[str, Any] = {}
        for (sensor, m), res in cal.results.items():
            coefficients.extend(res.coefficient_dicts())
            residuals.setdefault(sensor, {})[m] = res.summary()
        acc_fit = cal.results.get(("acc", cal.method))
        gyr_fit = cal.results.get(("gyr", cal.method))
        segments: list[dict[str, Any]] = []
        from strapcal.models import acc_forward, gyr_forward

        for row in self.segments.sort(["_file", "t_start"]).to_dicts():
            grp = "acc" if row["kind"] == "static" else "gyr"
            raw = [float(row[f"mean_{grp}_{a}"]) for a in "xyz"]
            fit = acc_fit if grp == "acc" else gyr_fit
            cal_mean: list[float] | None = None
            if fit is not None and fit.determined:
                f_o = fit.conversion.to_physical(np.array([raw]))
                fwd = acc_forward if grp == "acc" else gyr_forward
                cal_mean = fwd(fit.vector, f_o)[0].tolist()
            segments.append(
                {
                    "kind": row["kind"],
                    "t_start": float(row["t_start"]),
                    "t_end": float(row["t_end"]),
                    "n": int(row["n"]),
                    "raw_mean": raw,
                    "calibrated_mean": cal_mean,
                    "rejected": row["rejected"],
                }
            )
        conversions = {
            s: {
                "offset": list(c.offset),
                "scale": list(c.scale),
                "raw_unit": c.raw_unit,
                "source": c.source,
            }
            for s, c in cal.conversions.items()
        }
        return {
            "method": cal.method,
            "coefficients": coefficients,
            "segments": segments,
            "residuals": residuals,
            "conversions": conversions,
            "gyro": {
                "calibrated": cal.gyro_reason is None,
                "reason": cal.gyro_reason,
            },
            "sample_rate_hz": finite_or_none(self.sample_rate_hz),
        }


def detect_recording_segments(
    samples: pl.DataFrame,
    *,
    protocol: Protocol,
    rate: float,
    model: SensorModel | None,
    units: dict[str, str],
    source: str | None = None,
) -> pl.DataFrame:
    """The segments of a recording read outside a project, by the rule the pipeline's
    segment.detect uses (settings scaled to the protocol); ``source`` fills a ``_file`` column."""
    from strapcal.segment import SegmentParams, detect_segments

    result = detect_segments(
        samples,
        protocol=protocol,
        sample_rate_hz=rate,
        sensor_model=model,
        acc_raw_unit=units["acc"],
        gyr_raw_unit=units["gyr"],
        params=SegmentParams.for_protocol(protocol),
    )
    if source is None:
        return result.segments
    return result.segments.with_columns(pl.lit(source).alias("_file"))


def calibrate_file(
    file: Path,
    *,
    protocol: str,
    fmt: str | None = None,
    gyro_file: Path | None = None,
    sections: Path | None = None,
    rate_file: Path | None = None,
    rate_protocol: str = "eighteen_rate",
    sensor_model: SensorModel | None = None,
    raw_units: dict[str, str] | None = None,
    sample_rate_hz: float | None = None,
    time_unit: str | None = None,
    site: Site | None = None,
    method: str | None = None,
    require_gyro: bool = False,
    bits: int | None = None,
    signed: bool | None = None,
    nonlinearity: str = "auto",
    topic: str | None = None,
    instance: int | None = None,
) -> FileCalibration:
    """Calibrate one recording (see the module docstring).

    Parameters
    ----------
    file, fmt, gyro_file, sections, time_unit, topic, instance
        The recording and how to read it (:func:`strapcal.ingest.recording.read_recording`); a
        log (ULog, DataFlash, ROS bag) gives its own raw units.
    rate_file, rate_protocol
        A separate rate-table recording for the gyro triad, and its protocol.
    sensor_model
        Nominal conversion and rails of raw readings; ``None`` with ``raw_units``.
    raw_units
        ``{"acc", "gyr"}`` raw units when there is no sensor model (``counts``: the conversion
        comes from the data).
    require_gyro
        A recording that cannot calibrate the gyro is an error, not an accelerometer-only result.
    nonlinearity
        Hand-held: the accelerometer's ``S_nl`` ``auto`` (estimated on the axes the poses drive
        to both sides), ``fit`` or ``fix``.
    bits, signed
        A declared converter width and coding of raw counts without a sensor model: their rails
        (``[0, 2^bits - 1]`` or ``[-2^(bits-1), 2^(bits-1) - 1]``) are checked and saturation is
        judged against them. Without them, or a model's rails, nothing is called saturated.

    Raises
    ------
    ConfigError, InputError, FitError
        One line each; nothing is returned for a failed or non-converged fit.
    """
    from strapcal.ingest.recording import read_recording

    site = site or Site()
    if nonlinearity not in ("auto", "fit", "fix"):
        raise ConfigError(f"--nonlinearity {nonlinearity!r}: use auto, fit or fix")
    if method is not None and method not in TRIAD_METHODS + ROTATION_METHODS:
        raise ConfigError(f"--method {method!r}: use {', '.join(TRIAD_METHODS + ROTATION_METHODS)}")
    if sample_rate_hz is not None and not (math.isfinite(sample_rate_hz) and sample_rate_hz > 0):
        raise ConfigError(f"--sample-rate must be a positive number of Hz, got {sample_rate_hz}")
    if sensor_model is not None and raw_units is not None:
        raise ConfigError("give either --sensor-model or --raw-units, not both")
    from strapcal.ingest.readers import model_options
    from strapcal.ingest.recording import LOG_FORMATS

    # a log (ULog, DataFlash, ROS bag) says its own units; a table's are declared or SI
    is_log = (fmt or _format_or_none(file, gyro_file)) in LOG_FORMATS
    declared = sensor_model is not None or raw_units is not None
    if sensor_model is not None:
        units = {"acc": sensor_model.acc.raw_unit, "gyr": sensor_model.gyr.raw_unit}
    else:
        units = dict(raw_units or {"acc": "m/s^2", "gyr": "deg/s"})
    proto = protocol_of(protocol)
    extra = model_options(sensor_model, raw_units=units, bits=bits, signed=signed)

    def read(path: Path, second: Path | None) -> tuple[pl.DataFrame, float]:
        own = path == file
        log = is_log if own else _format_or_none(path, None) in LOG_FORMATS
        got = read_recording(
            path,
            fmt=fmt if own else None,
            gyro_file=second,
            sections=sections if own else None,
            time_unit=time_unit,
            sample_rate_hz=sample_rate_hz,
            acc_unit=None if log and not declared else units["acc"],
            gyr_unit=None if log and not declared else units["gyr"],
            topic=topic if own else None,
            instance=instance if own else None,
            extra=None if log else extra,
        )
        if log and not declared:
            units.update({k: got.raw_units[k] for k in ("acc", "gyr")})
        return got.samples, float(got.sample_rate_hz)

    samples, rate = read(file, gyro_file)
    seg = detect_recording_segments(
        samples, protocol=proto, rate=rate, model=sensor_model, units=units, source=str(file)
    )
    rate_seg = None
    if rate_file is not None:
        r_samples, r_rate = read(rate_file, None)
        rate_seg = detect_recording_segments(
            r_samples,
            protocol=protocol_of(rate_protocol),
            rate=r_rate,
            model=sensor_model,
            units=units,
            source=str(rate_file),
        )
    acc_conv, gyr_conv = session_conversions(
        model=sensor_model, acc_raw_unit=units["acc"], gyr_raw_unit=units["gyr"]
    )
    try:
        cal = calibrate_session(
            samples,
            seg,
            proto,
            site=site,
            acc_conversion=acc_conv,
            gyr_conversion=gyr_conv,
            sample_rate_hz=rate,
            method=method,
            gyr_rails=cast(Mapping[str, tuple[float, float]], extra["rails"]).get("gyr"),
            nonlinearity=cast(Nonlinearity, nonlinearity),
            acc_raw_unit=units["acc"],
            gyr_raw_unit=units["gyr"],
            rate_segments=rate_seg,
            require_gyro=require_gyro,
            what=str(file),
        )
    except FitError as exc:
        raise FitError(_explain(exc, seg, file)) from None
    if require_gyro and cal.gyro_reason is not None:
        raise FitError(f"{file}: gyro not calibrated: {cal.gyro_reason} (--require gyr)")
    all_seg = seg if rate_seg is None else pl.concat([seg, rate_seg], how="vertical_relaxed")
    return FileCalibration(calibration=cal, segments=all_seg, sample_rate_hz=rate, protocol=proto)


def _format_or_none(file: Path, gyro_file: Path | None) -> str | None:
    from strapcal.ingest.recording import guess_format

    try:
        return guess_format(file, gyro_file=gyro_file)
    except ConfigError:
        return None


def _explain(exc: FitError, seg: pl.DataFrame, file: Path) -> str:
    """The fit's error, with why no segment was usable where that is the cause."""
    text = str(exc)
    if "no accepted static segment" not in text:
        return text if str(file) in text else f"{file}: {text}"
    rows = seg.filter(pl.col("kind") == "static")
    if rows.height and rows["rejected"].drop_nulls().len() == rows.height:
        reasons = sorted(set(rows["rejected"].to_list()))
        if reasons == ["saturated"]:
            return (
                f"{file}: every static segment is saturated (readings at the sensor's declared "
                "rails); record within range or check the sensor model's rails"
            )
        return (
            f"{file}: no accepted static segment (all {rows.height} rejected: {', '.join(reasons)})"
        )
    return (
        f"{file}: no static segment detected; check the protocol and that the unit was held still"
    )
