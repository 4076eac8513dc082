"""``strapcal calibrate``: one-shot calibration of a recording, no project needed.

A thin layer over :func:`strapcal.calibration.file.calibrate_file` (also
:func:`strapcal.api.calibrate_file`): it reads the file through the readers of ``strapcal import``
(CSV and Parquet with columns found by name, imucal with ``--sections``, the imu_tk pair with
``--gyro-file``, PX4 ULog), detects segments with the rule of the ``segment.detect`` stage and
fits with the functions of the fit stages, so a project and this command give the same
coefficients for the same recording.

Output: coefficients, segments and residuals (``--json``: one JSON document on stdout with
``method``, ``coefficients``, ``segments``, ``residuals``, ``conversions`` and ``gyro``).
``-o FILE`` also writes the calibration file of the reported method
(:func:`strapcal.calfile.calibration_from_results`; what ``apply`` and ``export`` read),
atomically; a folder that does not exist is an error before any work. A fit that
fails or does not converge is a one-line error on stderr and exit code 1, never a result. A
recording that cannot calibrate the gyro (no rate plateaus, too few usable rotations) still gives
the accelerometer, with the reason on stderr; ``--require gyr`` makes that an error.

The module imports only the standard library and typer at start-up; numpy, polars and the fits
load inside the command. The command pins the BLAS thread pools to one thread before numpy loads
(its matrices are small; see :data:`_BLAS_THREAD_ENV`).
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from strapcal.cli._common import fail, help_text

__all__ = ["register"]

_CALIBRATE_DOC = """Calibrate the accelerometer and gyro triads of one recording; no project needed.

Detects the protocol's static poses (and rate plateaus or rotations) and fits them. With a rate
table (Eq. 14, 15) the iterated fit is printed beside the paper's one-step solution; without one,
--protocol ferraris (six poses, three known turns) or handheld (any number of poses in any
orientation joined by free rotations) calibrates the gyro from the rotations.

Raw counts of a sensor nobody described: --raw-units acc=counts,gyr=counts takes the conversion
(offset, scale) from the data itself. A sensor-model YAML file (--sensor-model FILE) declares
nominal offsets, scales and rails instead.

-o FILE writes the calibration file (conversion, parameters with standard errors, site, method,
input hashes) that apply and export read; --unit names the unit it is for.

A fit that does not converge is an error (exit 1), never a result.

Examples:
$ strapcal calibrate tilt.csv --protocol eighteen_position
$ strapcal calibrate raw.parquet --protocol eighteen_position --sensor-model adxl202_adxrs150 --rate-file rate.parquet --json
$ strapcal calibrate acc.txt --gyro-file gyr.txt --protocol handheld --raw-units acc=counts,gyr=counts --json
$ strapcal calibrate example_ferraris_session.csv --protocol ferraris --sample-rate 102.4 --json
$ strapcal calibrate session.csv --protocol ferraris --unit imu-7 -o imu-7.cal.json
"""


def _sensor_model(spec: str | None) -> Any:
    from strapcal.sensors import resolve_sensor_model

    return None if spec is None else resolve_sensor_model(spec)


def _site(gravity: float | None, latitude: float | None, height: float | None) -> Any:
    from strapcal.calibration.site import Site

    return Site.declared(
        gravity=gravity, latitude_deg=latitude, height_m=height, where="--gravity/--latitude"
    )


def _require(value: str | None) -> bool:
    from strapcal.errors import ConfigError

    if value is None:
        return False
    if value.strip() != "gyr":
        raise ConfigError(f"--require {value!r}: the only sensor that can be required is gyr")
    return True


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
        conv = doc["conversions"].get(sensor)
        if conv is not None:
            per = "g" if sensor == "acc" else "deg/s"
            off = ", ".join(f"{x:.6g}" for x in conv["offset"])
            sc = ", ".join(f"{x:.6g}" for x in conv["scale"])
            console.print(
                f"conversion: offset ({off}) {conv['raw_unit']}, scale ({sc}) "
                f"{conv['raw_unit']}/{per} [{conv['source']}]",
                markup=False,
            )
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


def _write_calibration(
    output: Path, result: Any, *, unit: str, sensor_model: str, site: Any, inputs: list[Path]
) -> None:
    """Write the calibration file of ``result``'s reported method (atomically)."""
    from strapcal.calfile import calibration_from_results, dumps_calibration, write_text_atomic
    from strapcal.datasets import sha256_file

    cal = result.calibration
    parts = [cal.results[(s, cal.method)] for s in ("acc", "gyr") if (s, cal.method) in cal.results]
    names = [p.name for p in inputs]
    keys = names if len(set(names)) == len(names) else [str(p) for p in inputs]
    c = calibration_from_results(
        parts,
        unit=unit,
        sensor_model=sensor_model,
        site=site,
        sessions={r.sensor: inputs[0].stem for r in parts},
        input_hashes={k: sha256_file(p) for k, p in zip(keys, inputs, strict=True)},
    )
    fmt = "yaml" if output.suffix.lower() in (".yaml", ".yml") else "json"
    write_text_atomic(output, dumps_calibration(c, fmt=fmt))  # type: ignore[arg-type]


def register(app: typer.Typer) -> None:
    """Add ``strapcal calibrate``."""

    @app.command("calibrate", help=help_text(_CALIBRATE_DOC))
    def calibrate(
        file: Annotated[
            Path,
            typer.Argument(
                help="The recording: CSV or Parquet (columns t, acc_x..z, gyr_x..z, temp_c found "
                "by name), an imucal file, the accelerometer file of an imu_tk pair, a PX4 .ulg, "
                "an ArduPilot DataFlash .bin or a ROS bag (.bag, .db3, .mcap)."
            ),
        ],
        protocol: Annotated[
            str,
            typer.Option(
                "--protocol",
                help="Protocol the recording followed: a shipped name (strapcal protocols) or a YAML file.",
            ),
        ],
        fmt: Annotated[
            str | None,
            typer.Option(
                "--format",
                help="csv, parquet, imucal, imu_tk, ulog, dataflash or rosbag (default: from the "
                "suffix).",
            ),
        ] = None,
        gyro_file: Annotated[
            Path | None,
            typer.Option(
                "--gyro-file", help="The gyro file of an imu_tk pair (FILE is the acc one)."
            ),
        ] = None,
        sections: Annotated[
            Path | None,
            typer.Option("--sections", help="imucal section list (JSON) of an imucal file."),
        ] = None,
        topic: Annotated[
            str | None,
            typer.Option(
                "--topic", help="Log topic or message to read (ULog, DataFlash, ROS bag)."
            ),
        ] = None,
        instance: Annotated[
            int | None,
            typer.Option("--instance", help="Sensor instance of a ULog or DataFlash log."),
        ] = None,
        rate_file: Annotated[
            Path | None,
            typer.Option("--rate-file", help="Separate rate-table recording for the gyro triad."),
        ] = None,
        rate_protocol: Annotated[
            str, typer.Option("--rate-protocol", "--gyro-protocol", help="Protocol of --rate-file.")
        ] = "eighteen_rate",
        sensor_model: Annotated[
            str | None,
            typer.Option(
                "--sensor-model",
                help="Sensor model of raw readings: a shipped name (e.g. adxl202_adxrs150) or a "
                "sensor-model YAML file (default: SI units, or --raw-units).",
            ),
        ] = None,
        sensor_preset: Annotated[
            str | None, typer.Option("--sensor-preset", hidden=True, help="Old --sensor-model.")
        ] = None,
        raw_units: Annotated[
            str | None,
            typer.Option(
                "--raw-units",
                help="Raw units without a sensor model: acc=m/s^2|g|counts,gyr=deg/s|rad/s|counts "
                "(counts: conversion from the data; default acc=m/s^2,gyr=deg/s).",
            ),
        ] = None,
        bits: Annotated[
            int | None,
            typer.Option(
                "--bits", help="Converter width of raw counts (with --signed/--unsigned)."
            ),
        ] = None,
        signed: Annotated[
            bool | None,
            typer.Option(
                "--signed/--unsigned",
                help="How the counts are coded (with --bits): their rails mark saturation.",
            ),
        ] = None,
        sample_rate: Annotated[
            float | None,
            typer.Option("--sample-rate", help="Sample rate, Hz (default: from the time column)."),
        ] = None,
        time_unit: Annotated[
            str | None,
            typer.Option("--time-unit", help="Unit of the time column: s, ms, us, ns or index."),
        ] = None,
        gravity: Annotated[
            float | None,
            typer.Option("--gravity", help="Local gravity, m/s^2 (default: g0 = 9.80665)."),
        ] = None,
        latitude: Annotated[
            float | None,
            typer.Option("--latitude", help="Site latitude, deg: local gravity from WGS84."),
        ] = None,
        height: Annotated[
            float | None, typer.Option("--height", help="Site height, m (with --latitude).")
        ] = None,
        method: Annotated[
            str | None,
            typer.Option(
                "--method",
                help="Fit to report: triad_lm (iterated) or paper_one_step with a rate table; "
                "ferraris or handheld without one (default: from the protocol).",
            ),
        ] = None,
        require: Annotated[
            str | None,
            typer.Option(
                "--require",
                help="gyr: fail when the recording cannot calibrate the gyro (default: the "
                "accelerometer result stands, with the reason on stderr).",
            ),
        ] = None,
        nonlinearity: Annotated[
            str,
            typer.Option(
                "--nonlinearity",
                help="Hand-held: the accelerometer's S_nl: auto (estimated on the axes the poses "
                "drive beyond 0.7 g both ways), fit or fix (held at 0).",
            ),
        ] = "auto",
        as_json: Annotated[
            bool, typer.Option("--json", help="Print one JSON document on stdout.")
        ] = False,
        output: Annotated[
            Path | None,
            typer.Option(
                "-o",
                "--output",
                metavar="FILE",
                help="Write the calibration file of the reported method (.json, or .yaml/.yml) "
                "for apply and export.",
            ),
        ] = None,
        unit: Annotated[
            str | None,
            typer.Option(
                "--unit",
                metavar="NAME",
                help="Unit the calibration file is for (default: the recording's file name "
                "without suffix); apply refuses recordings of other units.",
            ),
        ] = None,
    ) -> None:
        """Calibrate the accelerometer and gyro triads of one recording; no project needed."""
        from strapcal.errors import StrapcalError

        _pin_blas_threads()

        try:
            from strapcal.calibration.file import calibrate_file, parse_raw_units
            from strapcal.errors import ConfigError

            if sensor_model is not None and sensor_preset is not None:
                raise ConfigError("give --sensor-model once (--sensor-preset is its old name)")
            if output is not None:
                from strapcal.calfile import check_output_path

                check_output_path(output)
            model = _sensor_model(sensor_model or sensor_preset)
            site = _site(gravity, latitude, height)
            result = calibrate_file(
                file,
                protocol=protocol,
                fmt=fmt,
                gyro_file=gyro_file,
                sections=sections,
                rate_file=rate_file,
                rate_protocol=rate_protocol,
                sensor_model=model,
                raw_units=parse_raw_units(raw_units) if raw_units is not None else None,
                sample_rate_hz=sample_rate,
                time_unit=time_unit,
                site=site,
                method=method,
                require_gyro=_require(require),
                bits=bits,
                signed=signed,
                nonlinearity=nonlinearity,
                topic=topic,
                instance=instance,
            )
            if output is not None:
                inputs = [file, gyro_file, sections, rate_file]
                _write_calibration(
                    output,
                    result,
                    unit=unit or file.stem,
                    sensor_model="" if model is None else model.name,
                    site=site,
                    inputs=[p for p in inputs if p is not None],
                )
        except StrapcalError as exc:
            fail(str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
        doc = result.document()
        if doc["gyro"]["reason"] is not None:
            typer.echo(f"strapcal: gyro not calibrated: {doc['gyro']['reason']}", err=True)
        if as_json:
            typer.echo(json.dumps(doc, allow_nan=False))
        else:
            _print_rich(doc, doc["method"])
