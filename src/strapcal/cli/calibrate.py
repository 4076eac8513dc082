"""``strapcal calibrate``: one-shot triad calibration of a recording, no project needed.

Reads a CSV or Parquet file (columns found by name: ``t``, ``acc_x..z``, ``gyr_x..z``,
``temp_c``), detects segments against a protocol, fits the accelerometer triad on the static
poses (Eq. 14) and, where rate plateaus exist (in the same file or ``--gyro-file``), the gyro
triad (Eq. 15), and prints coefficients, segments and residuals (``--json``: one JSON document on
stdout).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Any

import typer

from strapcal.cli._common import fail, help_text

__all__ = ["register"]

_CALIBRATE_DOC = """Calibrate the accelerometer (and gyro) triad of one recording; no project needed.

Detects the protocol's static poses (and rate plateaus), fits Eq. (14) (and Eq. (15)) and prints
the coefficients beside the paper's one-step solution, with residuals.

Examples:
$ strapcal calibrate tilt.csv --protocol eighteen_position
$ strapcal calibrate raw.parquet --protocol eighteen_position --sensor-preset adxl202_adxrs150 --gyro-file rate.parquet --json
"""

_ACC_SI = {"m/s^2": 1.0, "g": 9.80665}
_GYR_SI = {"deg/s": 1.0, "rad/s": 180.0 / math.pi}


def _read_samples(path: Path) -> Any:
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
    missing = [c for c in ("t", "acc_x", "acc_y", "acc_z") if c not in cols]
    if missing:
        raise InputError(
            f"{path}: missing columns {missing} (found {frame.columns}); name them t, acc_x, acc_y, "
            "acc_z, gyr_x, gyr_y, gyr_z, temp_c"
        )
    exprs = [pl.col(src).cast(pl.Float64).alias(dst) for dst, src in cols.items()]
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
) -> Any:
    import numpy as np

    from strapcal.errors import InputError
    from strapcal.segment import detect_segments

    samples = _read_samples(path)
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
    return result.segments


def _usable(seg: Any, kind: str) -> Any:
    import polars as pl

    return seg.filter(
        (pl.col("kind") == kind)
        & pl.col("rejected").is_null()
        & ~pl.col("saturated").fill_null(False)
    )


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
    method: str,
) -> dict[str, Any]:
    import numpy as np
    import polars as pl

    from strapcal.errors import ConfigError, FitError
    from strapcal.fit.triad import fit_acc_triad, fit_gyr_triad, gravity_from_acc
    from strapcal.fit.uncertainty import segment_standard_errors
    from strapcal.models import G0, acc_forward, gyr_forward
    from strapcal.schemas import ACC, GYR

    if method not in ("triad_lm", "paper_one_step"):
        raise ConfigError(f"--method {method!r}: use triad_lm or paper_one_step")
    g = float(gravity) if gravity is not None else G0
    if not 9.7 < g < 9.9:
        raise ConfigError(f"--gravity {gravity!r} is not an Earth gravity (9.7..9.9 m/s^2)")
    if sample_rate is not None and not (math.isfinite(sample_rate) and sample_rate > 0):
        raise ConfigError(f"--sample-rate must be a positive number of Hz, got {sample_rate}")
    if gyro_file is not None and not gyro_file.is_file():
        what = "is a directory" if gyro_file.is_dir() else "no such file"
        raise ConfigError(f"--gyro-file {gyro_file}: {what}; give the rate-table recording")
    model, acc_u, gyr_u = _units(sensor_preset, raw_units)
    a_off, a_sc, w_off, w_sc = _convert(model, acc_u, gyr_u)
    seg = _detect(file, protocol=protocol, rate=sample_rate, model=model, acc_u=acc_u, gyr_u=gyr_u)
    seg = seg.with_columns(pl.lit(str(file)).alias("_file"))
    static = _usable(seg, "static")
    if static.height == 0:
        raise FitError(_why_none(seg, "static", file))

    def means(frame: Any, cols: tuple[str, ...], neff: str) -> tuple[Any, Any]:
        m = frame.select([f"mean_{c}" for c in cols]).to_numpy().astype(np.float64)
        s = frame.select([f"std_{c}" for c in cols]).to_numpy().astype(np.float64)
        return m, segment_standard_errors(s, frame[neff].fill_null(1.0).to_numpy())

    raw, raw_se = means(static, ACC, "n_eff_acc")
    f_o = (raw - a_off) / a_sc  # Eq. (10), nominal per-axis conversion
    sig = np.maximum(raw_se / abs(a_sc), 1e-9)
    fits: dict[tuple[str, str], Any] = {}
    for m in ("triad_lm", "paper_one_step"):
        try:
            fits[("acc", m)] = fit_acc_triad(f_o, sigma=sig, g_local=g, method=m)  # type: ignore[arg-type]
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
        ).with_columns(pl.lit(str(gyro_file)).alias("_file"))
    rate = _usable(gseg, "rate")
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
            fits[("acc", "triad_lm")], (a_raw - a_off) / a_sc, np.maximum(a_se / abs(a_sc), 1e-9)
        )
        for m in ("triad_lm", "paper_one_step"):
            fits[("gyr", m)] = fit_gyr_triad(
                w_o,
                sigma=w_sig,
                w_ref=w_ref,
                gravity=grav,
                gravity_sigma=grav_se,
                gravity_jac=grav_jac,
                gravity_param_cov=grav_cov,
                method=m,  # type: ignore[arg-type]
            )
    all_seg = pl.concat([seg, gseg], how="vertical_relaxed") if gyro_file is not None else seg
    return _document(fits, all_seg, method, (a_off, a_sc, w_off, w_sc), acc_forward, gyr_forward)


def _num(x: Any) -> float | None:
    if x is None:
        return None
    v = float(x)
    return v if math.isfinite(v) else None


def _document(
    fits: dict[tuple[str, str], Any],
    seg: Any,
    method: str,
    conv: tuple[float, float, float, float],
    acc_forward: Any,
    gyr_forward: Any,
) -> dict[str, Any]:
    import numpy as np

    from strapcal.models import ACC_UOM, GYR_UOM

    a_off, a_sc, w_off, w_sc = conv
    coefficients: list[dict[str, Any]] = []
    residuals: dict[str, Any] = {}
    for (sensor, m), fit in fits.items():
        uom = ACC_UOM if sensor == "acc" else GYR_UOM
        for p in fit.names:
            coefficients.append(
                {
                    "sensor": sensor,
                    "method": m,
                    "parameter": p,
                    "value": _num(fit.params[p]),
                    "se": _num(fit.se[p]),
                    "unit": uom[p],
                    "observable": bool(fit.observable[p]),
                }
            )
        residuals.setdefault(sensor, {})[m] = {
            "kind": fit.residual_kind,
            "rms_before": _num(fit.residual_rms_before),
            "rms_after": _num(fit.residual_rms_after),
            "chi2_reduced": _num(fit.chi2_reduced),
            "rank": fit.rank,
            "condition_number": _num(fit.condition_number),
            "n_iter": fit.n_iter,
            "converged": fit.converged,
            "notes": list(fit.notes),
        }
    acc_fit = fits.get(("acc", method))
    gyr_fit = fits.get(("gyr", method))
    segments: list[dict[str, Any]] = []
    for row in seg.sort(["_file", "t_start"]).to_dicts():
        kind = row["kind"]
        grp = "acc" if kind == "static" else "gyr"
        raw = [float(row[f"mean_{grp}_{a}"]) for a in "xyz"]
        cal: list[float] | None = None
        if grp == "acc" and acc_fit is not None:
            cal = acc_forward(acc_fit.vector, (np.array([raw]) - a_off) / a_sc)[0].tolist()
        elif grp == "gyr" and gyr_fit is not None:
            cal = gyr_forward(gyr_fit.vector, (np.array([raw]) - w_off) / w_sc)[0].tolist()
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
        table = Table(title=f"{sensor} triad ({method} beside paper_one_step)")
        for col in ("parameter", method, "se", "paper_one_step", "unit"):
            table.add_column(col)
        by = {(c["method"], c["parameter"]): c for c in rows}
        for p in dict.fromkeys(c["parameter"] for c in rows):
            a = by[(method, p)]
            b = by[("paper_one_step", p)]
            table.add_row(p, _fmt(a["value"]), _fmt(a["se"]), _fmt(b["value"]), a["unit"])
        console.print(table)
        info = doc["residuals"][sensor][method]
        console.print(
            f"residual RMS {info['rms_before']:.4g} -> {info['rms_after']:.4g}, rank {info['rank']}, "
            f"condition {info['condition_number']:.3g}"
        )
        for note in info["notes"]:
            console.print(f"  note: {note}")
    n_ok = sum(1 for s in doc["segments"] if s["rejected"] is None)
    console.print(f"{len(doc['segments'])} segments, {n_ok} accepted")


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
            str,
            typer.Option("--method", help="Fit to report: triad_lm (iterated) or paper_one_step."),
        ] = "triad_lm",
        as_json: Annotated[
            bool, typer.Option("--json", help="Print one JSON document on stdout.")
        ] = False,
    ) -> None:
        """Calibrate the accelerometer (and gyro) triad of one recording; no project needed."""
        from strapcal.errors import StrapcalError

        try:
            doc = _calibrate(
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
            _print_rich(doc, method)
