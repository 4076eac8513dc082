"""``strapcal calibrate``: one-shot triad calibration of a recording, no project needed.

Reads a CSV or Parquet file (columns found by name: ``t``, ``acc_x..z``, ``gyr_x..z``,
``temp_c``; or a sample index such as ``n_samples`` with ``--sample-rate``), detects segments
against a protocol, fits the accelerometer triad on the static poses (Eq. 14) and, where rate
plateaus exist (in the same file or ``--gyro-file``), the gyro triad (Eq. 15), and prints
coefficients, segments and residuals (``--json``: one JSON document on stdout,
``{"coefficients": [...], "segments": [...], "residuals": {...}}``).

Without a rate table the gyro is calibrated from rotations: a ``ferraris`` protocol (six poses and
three known-angle turns, :func:`strapcal.fit.ferraris.fit_ferraris`) or a ``handheld`` one
(static poses in unknown orientations joined by free rotations,
:func:`strapcal.fit.handheld.fit_handheld`); their coefficient rows carry the methods
``ferraris`` / ``handheld`` for both triads.

The module imports only the standard library and typer at start-up; numpy, polars and the fits
load inside the command, and scipy only where a solver needs it (the hand-held path needs none).
The command pins the BLAS thread pools to one thread before numpy loads (its matrices are small;
see :data:`_BLAS_THREAD_ENV`).
"""

from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from strapcal.cli._common import fail, help_text

__all__ = ["register"]

_CALIBRATE_DOC = """Calibrate the accelerometer (and gyro) triad of one recording; no project needed.

Detects the protocol's static poses (and rate plateaus), fits Eq. (14) (and Eq. (15)) and prints
the coefficients beside the paper's one-step solution, with residuals.

Without a rate table, --protocol ferraris (six poses, three known turns) or handheld (poses in any
orientation joined by free rotations) calibrates the gyro from the rotations.

Examples:
$ strapcal calibrate tilt.csv --protocol eighteen_position
$ strapcal calibrate raw.parquet --protocol eighteen_position --sensor-preset adxl202_adxrs150 --gyro-file rate.parquet --json
$ strapcal calibrate session.parquet --protocol handheld --sensor-preset mpu6050 --json
$ strapcal calibrate ferraris.csv --protocol ferraris --sample-rate 102.4 --json
"""

_ACC_SI = {"m/s^2": 1.0, "g": 9.80665}
_GYR_SI = {"deg/s": 1.0, "rad/s": 180.0 / math.pi}


_INDEX = ("n_samples", "sample", "samples", "index", "sample_index")


def _read_samples(path: Path, *, sample_rate: float | None = None) -> Any:
    import polars as pl

    from strapcal.errors import InputError

    if path.is_dir():
        raise InputError(f"{path}: is a directory; give the recording file inside it")
    if not path.is_file():
        raise InputError(f"{path}: no such file; check the path")
    suffix = path.suffix.lower()
    try:
        if suffix in (".parquet", ".pq"):
            frame = pl.read_parquet(path)
        elif suffix in (".csv", ".txt"):
            frame = pl.read_csv(path, infer_schema_length=10000)
        else:
            raise InputError(f"{path}: unknown file type {suffix!r}; give a .csv or .parquet file")
    except (pl.exceptions.PolarsError, OSError) as exc:
        raise InputError(f"{path}: cannot read ({str(exc).splitlines()[0]})") from None
    lower = {c.lower().strip(): c for c in frame.columns}
    names = {"t": ("t", "time", "time_s", "timestamp")}
    cols: dict[str, str] = {}
    for want, aliases in names.items():
        for a in aliases:
            if a in lower:
                cols[want] = lower[a]
                break
    for grp in ("acc", "gyr"):
        for ax in "xyz":
            key = f"{grp}_{ax}"
            if key in lower:
                cols[key] = lower[key]
    if "temp_c" in lower:
        cols["temp_c"] = lower["temp_c"]
    index = next((lower[a] for a in _INDEX if a in lower), None)
    missing = [c for c in ("t", "acc_x", "acc_y", "acc_z") if c not in cols]
    if missing == ["t"] and index is not None and sample_rate is not None:
        missing = []  # t = index / rate below
    if missing:
        hint = (
            f"; or give --sample-rate to time the {index!r} index column"
            if missing == ["t"] and index is not None
            else ""
        )
        raise InputError(
            f"{path}: missing columns {missing} (found {frame.columns}); name them t, acc_x, acc_y, "
            f"acc_z, gyr_x, gyr_y, gyr_z, temp_c{hint}"
        )
    exprs = [pl.col(src).cast(pl.Float64).alias(dst) for dst, src in cols.items()]
    if "t" not in cols and index is not None and sample_rate is not None:
        exprs.append((pl.col(index).cast(pl.Float64) / sample_rate).alias("t"))
    out = frame.select(exprs)
    for key in ("gyr_x", "gyr_y", "gyr_z"):
        if key not in out.columns:
            out = out.with_columns(pl.lit(0.0).alias(key))
    if "temp_c" not in out.columns:
        out = out.with_columns(pl.lit(None, dtype=pl.Float64).alias("temp_c"))
    return out.select(["t", "acc_x", "acc_y", "acc_z", "gyr_x", "gyr_y", "gyr_z", "temp_c"])


def _protocol(name: str) -> Any:
    from strapcal.protocols import loader

    p = Path(name)
    if p.suffix in (".yaml", ".yml") and p.is_file():
        return loader.read(p)
    return loader.get(name)


def _units(preset: str | None, raw_units: str | None) -> tuple[Any, str, str]:
    from strapcal.errors import ConfigError
    from strapcal.sensors import get_sensor_model

    if preset is not None and raw_units is not None:
        raise ConfigError("give either --sensor-preset or --raw-units, not both")
    if preset is not None:
        model = get_sensor_model(preset)
        return model, model.acc.raw_unit, model.gyr.raw_unit
    acc_u, gyr_u = "m/s^2", "deg/s"
    if raw_units:
        for part in raw_units.split(","):
            key, _, val = part.partition("=")
            key, val = key.strip(), val.strip()
            if key == "acc":
                acc_u = val
            elif key == "gyr":
                gyr_u = val
            else:
                raise ConfigError(f"--raw-units: unknown group {key!r}; use acc=UNIT,gyr=UNIT")
    if acc_u not in _ACC_SI or gyr_u not in _GYR_SI:
        raise ConfigError(
            f"--raw-units acc={acc_u},gyr={gyr_u}: without --sensor-preset the raw units must be "
            f"acc in {sorted(_ACC_SI)} and gyr in {sorted(_GYR_SI)}"
        )
    return None, acc_u, gyr_u


def _convert(model: Any, acc_u: str, gyr_u: str) -> tuple[float, float, float, float]:
    """(acc offset, acc raw per m/s^2, gyr offset, gyr raw per deg/s)."""
    from strapcal.models import G0

    if model is not None:
        return model.acc.offset, model.acc.scale / G0, model.gyr.offset, model.gyr.scale
    return 0.0, 1.0 / _ACC_SI[acc_u], 0.0, 1.0 / _GYR_SI[gyr_u]


def _segment_params(protocol: Any) -> Any:
    """Detection settings scaled to the protocol's shortest still or rate step.

    The defaults (0.4 s window, 0.25 s margins, 1 s minimum) suit steps of 2 s and more; shorter
    steps (the 18-position schedule holds each pose 1 s) get a window of a fifth, margins of a
    tenth and a minimum of 0.3 of the shortest step.
    """
    from strapcal.segment import SegmentParams

    durations = [s.duration_s for s in protocol.steps if s.kind in ("static", "rate")]
    shortest = min(durations) if durations else 2.0
    if shortest >= 2.0:
        return SegmentParams()
    return SegmentParams(
        window_s=min(0.4, shortest / 5.0),
        margin_s=min(0.25, shortest / 10.0),
        min_static_s=min(1.0, 0.3 * shortest),
    )


def _detect(
    path: Path, *, protocol: str, rate: float | None, model: Any, acc_u: str, gyr_u: str
) -> tuple[Any, float, Any, Any]:
    """``(samples, sample rate, protocol, segments)`` of one recording."""
    import numpy as np

    from strapcal.errors import InputError
    from strapcal.segment import detect_segments

    samples = _read_samples(path, sample_rate=rate)
    t = samples["t"].to_numpy()
    if rate is None:
        dt = np.diff(t)
        if dt.size == 0 or not np.all(np.isfinite(dt)) or np.median(dt) <= 0:
            raise InputError(
                f"{path}: t must be strictly increasing seconds; or give --sample-rate"
            )
        rate = float(1.0 / np.median(dt))
    proto = _protocol(protocol)
    result = detect_segments(
        samples,
        protocol=proto,
        sample_rate_hz=rate,
        sensor_model=model,
        acc_raw_unit=acc_u,
        gyr_raw_unit=gyr_u,
        params=_segment_params(proto),
    )
    return samples, rate, proto, result.segments


def _why_none(seg: Any, kind: str, path: Path) -> str:
    import polars as pl

    rows = seg.filter(pl.col("kind") == kind)
    what = "static segment" if kind == "static" else "rate plateau"
    if rows.height and rows["rejected"].drop_nulls().len() == rows.height:
        reasons = sorted(set(rows["rejected"].to_list()))
        if reasons == ["saturated"]:
            return f"{path}: every {what} is saturated (readings at the sensor's rails); record within range"
        return f"{path}: no accepted {what} (all {rows.height} rejected: {', '.join(reasons)})"
    return f"{path}: no {what} detected; check the protocol and that the unit was held still"


_TRIAD_METHODS = ("triad_lm", "paper_one_step")
_ROTATION_METHODS = ("handheld", "ferraris")


def _rotation_method(proto: Any) -> str | None:
    """``ferraris`` when the protocol has the Ferraris step labels, ``handheld`` when it has free
    rotations and no rate plateaus, else ``None`` (rate-table protocols)."""
    from strapcal.fit.ferraris import FERRARIS_POSES, FERRARIS_ROTATIONS

    labels = {s.label for s in proto.steps}
    kinds = {s.kind for s in proto.steps}
    if set(FERRARIS_POSES + FERRARIS_ROTATIONS) <= labels:
        return "ferraris"
    if "rotation" in kinds and "rate" not in kinds:
        return "handheld"
    return None


def _num(x: Any) -> float | None:
    if x is None:
        return None
    v = float(x)
    return v if math.isfinite(v) else None


def _entry(
    *,
    names: tuple[str, ...],
    params: dict[str, float | None],
    se: dict[str, float | None],
    observable: dict[str, bool],
    vector: Any,
    residuals: dict[str, Any],
) -> dict[str, Any]:
    """One (sensor, method) result: its parameters, the vector its forward model takes and the
    residual summary."""
    return {
        "names": names,
        "params": params,
        "se": se,
        "observable": observable,
        "vector": vector,
        "residuals": residuals,
    }


def _triad_entry(fit: Any, *, notes: tuple[str, ...] = ()) -> dict[str, Any]:
    return _entry(
        names=fit.names,
        params=fit.params,
        se=fit.se,
        observable=fit.observable,
        vector=fit.vector,
        residuals={
            "kind": fit.residual_kind,
            "rms_before": _num(fit.residual_rms_before),
            "rms_after": _num(fit.residual_rms_after),
            "chi2_reduced": _num(fit.chi2_reduced),
            "rank": fit.rank,
            "condition_number": _num(fit.condition_number),
            "n_iter": fit.n_iter,
            "converged": fit.converged,
            "notes": [*fit.notes, *notes],
        },
    )


def _calibrate_handheld(
    *,
    file: Path,
    samples: Any,
    seg: Any,
    model: Any,
    conv: tuple[float, float, float, float],
    g: float,
) -> dict[tuple[str, str], dict[str, Any]]:
    """Both triads from the static poses and the motions between them (Tedaldi et al.)."""
    import numpy as np

    from strapcal.errors import FitError
    from strapcal.fit.handheld import fit_handheld
    from strapcal.models import GYR_PARAMS
    from strapcal.schemas import ACC, GYR
    from strapcal.segment.select import usable_segments

    a_off, a_sc, w_off, w_sc = conv
    static = usable_segments(seg, "static")
    if static.height == 0:
        raise FitError(_why_none(seg, "static", file))
    xa = samples.select(list(ACC)).to_numpy().astype(np.float64)
    xg = samples.select(list(GYR)).to_numpy().astype(np.float64)
    sat = None
    if model is not None:
        sat = np.any((xg <= model.gyr.rail_low) | (xg >= model.gyr.rail_high), axis=1)
    try:
        fit = fit_handheld(
            t=samples["t"].to_numpy().astype(np.float64),
            f_o=(xa - a_off) / a_sc,  # Eq. (10)
            w_o=(xg - w_off) / w_sc,  # Eq. (17)
            static=static.select(["i_start", "i_end"]).to_numpy().astype(np.int64),
            g_local=g,
            saturated=sat,
            acc_fixed={f"S_nl_{a}": 0.0 for a in "xyz"},  # hand-held poses rarely reach +-1 g
        )
    except FitError as exc:
        raise FitError(f"{file}: {exc}") from None
    dropped = tuple(f"motion after pose {k} dropped: {why}" for k, why in fit.dropped)
    gyr = _entry(
        names=GYR_PARAMS,
        params=fit.gyr_params,
        se=fit.gyr_se,
        observable=fit.gyr_observable,
        vector=fit.gyr_vector,
        residuals={
            "kind": "gravity_direction_deg",
            "rms_before": None,
            "rms_after": _num(fit.residual_rms_deg),
            "chi2_reduced": None,
            "rank": fit.rank,
            "condition_number": _num(fit.condition),
            "n_iter": fit.n_iter,
            "converged": fit.converged,
            "notes": [
                f"{fit.n_motions} motions between {fit.n_poses} poses; residual: angle between "
                "the integrated and the observed gravity direction, deg",
                *fit.notes,
                *dropped,
            ],
        },
    )
    return {("acc", "handheld"): _triad_entry(fit.acc), ("gyr", "handheld"): gyr}


def _calibrate_ferraris(
    *,
    file: Path,
    samples: Any,
    seg: Any,
    proto: Any,
    rate: float,
    conv: tuple[float, float, float, float],
    g: float,
) -> dict[tuple[str, str], dict[str, Any]]:
    """Both triads from six poses and three known-angle rotations (Ferraris et al.)."""
    import numpy as np
    import polars as pl

    from strapcal.errors import FitError
    from strapcal.fit.ferraris import (
        FERRARIS_POSES,
        FERRARIS_ROTATIONS,
        ferraris_sections,
        fit_ferraris,
    )
    from strapcal.models import ACC_PARAMS, GYR_PARAMS, acc_forward
    from strapcal.schemas import ACC, GYR

    a_off, a_sc, w_off, w_sc = conv
    accepted = seg.filter(pl.col("rejected").is_null()).sort("t_start")
    sections, angle, missing = ferraris_sections(accepted, proto)
    if missing:
        raise FitError(
            f"{file}: no accepted segment for the Ferraris step {missing[0]!r} "
            f"({len(sections)} of 9 found); check the recording follows the protocol's order"
        )
    xa = samples.select(list(ACC)).to_numpy().astype(np.float64)
    xg = samples.select(list(GYR)).to_numpy().astype(np.float64)
    f_o = (xa - a_off) / a_sc  # Eq. (10)
    w_o = (xg - w_off) / w_sc  # Eq. (17)
    try:
        fit = fit_ferraris(
            acc=f_o,
            gyr=w_o,
            sections=sections,
            sample_rate_hz=rate,
            g_local=g,
            expected_angle_deg=angle,
        )
    except FitError as exc:
        raise FitError(f"{file}: {exc}") from None
    acc_vec = np.where(fit.acc_observable, fit.acc_params, 0.0)  # S_nl held at 0
    poses = np.array([f_o[slice(*sections[k])].mean(axis=0) for k in FERRARIS_POSES])
    norm_before = np.linalg.norm(poses, axis=1) - g
    norm_after = np.linalg.norm(acc_forward(acc_vec, poses), axis=1) - g
    angles = np.array([fit.angles_deg[k] for k in FERRARIS_ROTATIONS])

    def table(names: tuple[str, ...], val: Any, se: Any, obs: Any) -> tuple[Any, Any, Any]:
        ok = [bool(o) for o in obs]
        return (
            {n: (_num(val[j]) if ok[j] else None) for j, n in enumerate(names)},
            {n: (_num(se[j]) if ok[j] else None) for j, n in enumerate(names)},
            {n: ok[j] for j, n in enumerate(names)},
        )

    a_p, a_s, a_o = table(ACC_PARAMS, fit.acc_params, fit.acc_se, fit.acc_observable)
    g_p, g_s, g_o = table(GYR_PARAMS, fit.gyr_params, fit.gyr_se, np.ones(12, dtype=bool))
    acc = _entry(
        names=ACC_PARAMS,
        params=a_p,
        se=a_s,
        observable=a_o,
        vector=acc_vec,
        residuals={
            "kind": "norm",
            "rms_before": _num(np.sqrt(np.mean(norm_before**2))),
            "rms_after": _num(np.sqrt(np.mean(norm_after**2))),
            "chi2_reduced": None,
            "rank": 9,
            "condition_number": _num(np.linalg.cond(fit.acc_box)),
            "n_iter": 1,
            "converged": None,
            "notes": ["closed form over the six poses; S_nl not observable (held at 0)"],
        },
    )
    gyr = _entry(
        names=GYR_PARAMS,
        params=g_p,
        se=g_s,
        observable=g_o,
        vector=fit.gyr_params,
        residuals={
            "kind": "rotation_angle_deg",
            "rms_before": _num(np.sqrt(np.mean((angles - angle) ** 2))),
            "rms_after": None,
            "chi2_reduced": None,
            "rank": 9,
            "condition_number": _num(np.linalg.cond(fit.gyr_box)),
            "n_iter": 1,
            "converged": None,
            "notes": [
                "closed form: three rotations determine the 3x3 gyro map exactly (no residual)",
                "integrated angles "
                + ", ".join(f"{k} {fit.angles_deg[k]:.2f}" for k in FERRARIS_ROTATIONS)
                + f" deg (expected {angle:.0f}) at {rate:.6g} Hz",
            ],
        },
    )
    return {("acc", "ferraris"): acc, ("gyr", "ferraris"): gyr}


def _calibrate(
    *,
    file: Path,
    gyro_file: Path | None,
    protocol: str,
    gyro_protocol: str,
    sensor_preset: str | None,
    raw_units: str | None,
    sample_rate: float | None,
    gravity: float | None,
    method: str | None,
) -> tuple[dict[str, Any], str]:
    """The JSON document and the method it reports first."""
    import numpy as np
    import polars as pl

    from strapcal.errors import ConfigError, FitError
    from strapcal.models import G0

    if method is not None and method not in _TRIAD_METHODS + _ROTATION_METHODS:
        raise ConfigError(
            f"--method {method!r}: use {', '.join(_TRIAD_METHODS + _ROTATION_METHODS)}"
        )
    g = float(gravity) if gravity is not None else G0
    if not 9.7 < g < 9.9:
        raise ConfigError(f"--gravity {gravity!r} is not an Earth gravity (9.7..9.9 m/s^2)")
    if sample_rate is not None and not (math.isfinite(sample_rate) and sample_rate > 0):
        raise ConfigError(f"--sample-rate must be a positive number of Hz, got {sample_rate}")
    if gyro_file is not None and not gyro_file.is_file():
        what = "is a directory" if gyro_file.is_dir() else "no such file"
        raise ConfigError(f"--gyro-file {gyro_file}: {what}; give the rate-table recording")
    model, acc_u, gyr_u = _units(sensor_preset, raw_units)
    conv = _convert(model, acc_u, gyr_u)
    a_off, a_sc, w_off, w_sc = conv
    samples, rate_hz, proto, seg = _detect(
        file, protocol=protocol, rate=sample_rate, model=model, acc_u=acc_u, gyr_u=gyr_u
    )
    seg = seg.with_columns(pl.lit(str(file)).alias("_file"))
    inferred = _rotation_method(proto)
    if method is None:
        method = inferred if inferred is not None and gyro_file is None else "triad_lm"
    if method in _ROTATION_METHODS:
        if gyro_file is not None:
            raise ConfigError(
                f"--method {method} calibrates the gyro from the rotations in {file}; "
                "drop --gyro-file (or use --method triad_lm)"
            )
        if method == "ferraris":
            if inferred != "ferraris":
                raise ConfigError(
                    f"--method ferraris needs a protocol with the steps x_p .. z_rot; "
                    f"{proto.name!r} has none: use --protocol ferraris"
                )
            fits = _calibrate_ferraris(
                file=file, samples=samples, seg=seg, proto=proto, rate=rate_hz, conv=conv, g=g
            )
        else:
            fits = _calibrate_handheld(
                file=file, samples=samples, seg=seg, model=model, conv=conv, g=g
            )
        return _document(fits, seg, method, conv), method

    from strapcal.fit.triad import fit_acc_triad, fit_gyr_triad, gravity_from_acc
    from strapcal.fit.uncertainty import segment_standard_errors
    from strapcal.schemas import ACC, GYR
    from strapcal.segment.select import usable_segments

    static = usable_segments(seg, "static")
    if static.height == 0:
        raise FitError(_why_none(seg, "static", file))

    def means(frame: Any, cols: tuple[str, ...], neff: str) -> tuple[Any, Any]:
        m = frame.select([f"mean_{c}" for c in cols]).to_numpy().astype(np.float64)
        s = frame.select([f"std_{c}" for c in cols]).to_numpy().astype(np.float64)
        return m, segment_standard_errors(s, frame[neff].fill_null(1.0).to_numpy())

    raw, raw_se = means(static, ACC, "n_eff_acc")
    f_o = (raw - a_off) / a_sc  # Eq. (10), nominal per-axis conversion
    sig = np.maximum(raw_se / abs(a_sc), 1e-9)
    triads: dict[tuple[str, str], Any] = {}
    for m in _TRIAD_METHODS:
        try:
            triads[("acc", m)] = fit_acc_triad(f_o, sigma=sig, g_local=g, method=m)  # type: ignore[arg-type]
        except FitError as exc:
            raise FitError(f"{file}: {exc}") from None

    gseg = seg
    if gyro_file is not None:
        gseg = _detect(
            gyro_file,
            protocol=gyro_protocol,
            rate=sample_rate,
            model=model,
            acc_u=acc_u,
            gyr_u=gyr_u,
        )[3].with_columns(pl.lit(str(gyro_file)).alias("_file"))
    rate = usable_segments(gseg, "rate")
    if gyro_file is not None and rate.height == 0:
        raise FitError(_why_none(gseg, "rate", gyro_file))
    if rate.height:
        w_raw, w_se = means(rate, GYR, "n_eff_gyr")
        w_o = (w_raw - w_off) / w_sc  # Eq. (17)
        w_sig = np.maximum(w_se / abs(w_sc), 1e-9)
        w_ref = rate.select(["cmd_wx", "cmd_wy", "cmd_wz"]).to_numpy().astype(np.float64)
        if not np.all(np.isfinite(w_ref)):
            raise FitError(
                "rate plateaus without commanded rate vectors: use a rate-table protocol"
            )
        a_raw, a_se = means(rate, ACC, "n_eff_acc")
        grav, grav_se, grav_jac, grav_cov = gravity_from_acc(
            triads[("acc", "triad_lm")], (a_raw - a_off) / a_sc, np.maximum(a_se / abs(a_sc), 1e-9)
        )
        for m in _TRIAD_METHODS:
            triads[("gyr", m)] = fit_gyr_triad(
                w_o,
                sigma=w_sig,
                w_ref=w_ref,
                gravity=grav,
                gravity_sigma=grav_se,
                gravity_jac=grav_jac,
                gravity_param_cov=grav_cov,
                method=m,  # type: ignore[arg-type]
            )
    note: tuple[str, ...] = ()
    if not rate.height and inferred is not None:
        note = (f"no gyro fit: use --method {inferred} to calibrate it from the rotations",)
    all_seg = pl.concat([seg, gseg], how="vertical_relaxed") if gyro_file is not None else seg
    fits = {k: _triad_entry(v, notes=note if k[0] == "acc" else ()) for k, v in triads.items()}
    return _document(fits, all_seg, method, conv), method


def _document(
    fits: dict[tuple[str, str], dict[str, Any]],
    seg: Any,
    method: str,
    conv: tuple[float, float, float, float],
) -> dict[str, Any]:
    import numpy as np

    from strapcal.models import ACC_UOM, GYR_UOM, acc_forward, gyr_forward

    a_off, a_sc, w_off, w_sc = conv
    coefficients: list[dict[str, Any]] = []
    residuals: dict[str, Any] = {}
    for (sensor, m), fit in fits.items():
        uom = ACC_UOM if sensor == "acc" else GYR_UOM
        for p in fit["names"]:
            coefficients.append(
                {
                    "sensor": sensor,
                    "method": m,
                    "parameter": p,
                    "value": _num(fit["params"][p]),
                    "se": _num(fit["se"][p]),
                    "unit": uom[p],
                    "observable": bool(fit["observable"][p]),
                }
            )
        residuals.setdefault(sensor, {})[m] = fit["residuals"]
    acc_fit = fits.get(("acc", method))
    gyr_fit = fits.get(("gyr", method))
    segments: list[dict[str, Any]] = []
    for row in seg.sort(["_file", "t_start"]).to_dicts():
        kind = row["kind"]
        grp = "acc" if kind == "static" else "gyr"
        raw = [float(row[f"mean_{grp}_{a}"]) for a in "xyz"]
        cal: list[float] | None = None
        if grp == "acc" and acc_fit is not None:
            cal = acc_forward(acc_fit["vector"], (np.array([raw]) - a_off) / a_sc)[0].tolist()
        elif grp == "gyr" and gyr_fit is not None:
            cal = gyr_forward(gyr_fit["vector"], (np.array([raw]) - w_off) / w_sc)[0].tolist()
        segments.append(
            {
                "kind": kind,
                "t_start": float(row["t_start"]),
                "t_end": float(row["t_end"]),
                "n": int(row["n"]),
                "raw_mean": raw,
                "calibrated_mean": cal,
                "rejected": row["rejected"],
            }
        )
    return {"coefficients": coefficients, "segments": segments, "residuals": residuals}


def _fmt(v: float | None) -> str:
    return "unobservable" if v is None else f"{v:.6g}"


def _print_rich(doc: dict[str, Any], method: str) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    for sensor in ("acc", "gyr"):
        rows = [c for c in doc["coefficients"] if c["sensor"] == sensor]
        if not rows:
            continue
        methods = list(dict.fromkeys(c["method"] for c in rows))
        first = method if method in methods else methods[0]
        others = [m for m in methods if m != first]
        beside = f" beside {', '.join(others)}" if others else ""
        table = Table(title=f"{sensor} triad ({first}{beside})")
        for col in ("parameter", first, "se", *others, "unit"):
            table.add_column(col)
        by = {(c["method"], c["parameter"]): c for c in rows}
        for p in dict.fromkeys(c["parameter"] for c in rows):
            a = by[(first, p)]
            rest = [_fmt(by[(m, p)]["value"]) if (m, p) in by else "" for m in others]
            table.add_row(p, _fmt(a["value"]), _fmt(a["se"]), *rest, a["unit"])
        console.print(table)
        info = doc["residuals"][sensor][first]
        before = "" if info["rms_before"] is None else f"{info['rms_before']:.4g} -> "
        after = "-" if info["rms_after"] is None else f"{info['rms_after']:.4g}"
        cond = "-" if info["condition_number"] is None else f"{info['condition_number']:.3g}"
        console.print(
            f"residual ({info['kind']}) RMS {before}{after}, rank {info['rank']}, condition {cond}"
        )
        for note in info["notes"]:
            console.print(f"  note: {note}", markup=False)
    n_ok = sum(1 for s in doc["segments"] if s["rejected"] is None)
    console.print(f"{len(doc['segments'])} segments, {n_ok} accepted")


#: Thread pools of the linear-algebra libraries for this command: its matrices are at most a few
#: hundred rows, where a BLAS thread pool only costs (measured: 0.2 s of CPU and up to 0.3 s of
#: wall on the hand-held benchmark recording on 2 busy cores). A user's own settings win.
_BLAS_THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _pin_blas_threads() -> None:
    """Apply :data:`_BLAS_THREAD_ENV` before numpy loads (no effect once it has: the pools are
    sized when the library loads, e.g. in an interpreter that already uses numpy)."""
    if "numpy" in sys.modules:
        return
    for name, value in _BLAS_THREAD_ENV.items():
        os.environ.setdefault(name, value)


def register(app: typer.Typer) -> None:
    """Add ``strapcal calibrate``."""

    @app.command("calibrate", help=help_text(_CALIBRATE_DOC))
    def calibrate(
        file: Annotated[
            Path,
            typer.Argument(
                help="CSV or Parquet recording with columns t, acc_x..z and optionally gyr_x..z, temp_c."
            ),
        ],
        protocol: Annotated[
            str,
            typer.Option(
                "--protocol",
                help="Protocol the recording followed: a shipped name (strapcal protocols) or a YAML file.",
            ),
        ],
        gyro_file: Annotated[
            Path | None,
            typer.Option("--gyro-file", help="Separate rate-table recording for the gyro triad."),
        ] = None,
        gyro_protocol: Annotated[
            str, typer.Option("--gyro-protocol", help="Protocol of --gyro-file.")
        ] = "eighteen_rate",
        sensor_preset: Annotated[
            str | None,
            typer.Option(
                "--sensor-preset",
                help="Sensor model of raw readings, e.g. adxl202_adxrs150 (default: SI units).",
            ),
        ] = None,
        raw_units: Annotated[
            str | None,
            typer.Option(
                "--raw-units",
                help="Units of SI-like readings, e.g. acc=g,gyr=rad/s (default acc=m/s^2,gyr=deg/s).",
            ),
        ] = None,
        sample_rate: Annotated[
            float | None, typer.Option("--sample-rate", help="Sample rate, Hz (default: from t).")
        ] = None,
        gravity: Annotated[
            float | None,
            typer.Option("--gravity", help="Local gravity, m/s^2 (default: g0 = 9.80665)."),
        ] = None,
        method: Annotated[
            str | None,
            typer.Option(
                "--method",
                help="Fit to report: triad_lm (iterated) or paper_one_step with a rate table; "
                "ferraris or handheld without one (default: from the protocol).",
            ),
        ] = None,
        as_json: Annotated[
            bool, typer.Option("--json", help="Print one JSON document on stdout.")
        ] = False,
    ) -> None:
        """Calibrate the accelerometer (and gyro) triad of one recording; no project needed."""
        from strapcal.errors import StrapcalError

        _pin_blas_threads()

        try:
            doc, shown = _calibrate(
                file=file,
                gyro_file=gyro_file,
                protocol=protocol,
                gyro_protocol=gyro_protocol,
                sensor_preset=sensor_preset,
                raw_units=raw_units,
                sample_rate=sample_rate,
                gravity=gravity,
                method=method,
            )
        except StrapcalError as exc:
            fail(str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
        if as_json:
            typer.echo(json.dumps(doc, allow_nan=False))
        else:
            _print_rich(doc, shown)
