"""``strapcal noise``: the noise model of a static recording (Allan deviation), no project needed.

Reads the recording through the readers of ``strapcal import`` and ``strapcal calibrate``
(:func:`strapcal.ingest.recording.read_recording`), converts it to SI units with the calibration
core's conversion (:func:`strapcal.calibration.core.session_conversions`: the sensor model's
nominal one, or the exact one of an SI unit), and fits the white noise density, the bias
instability (with its tau) and the random walk of every axis (:mod:`strapcal.noise.measure`,
the functions of the ``noise.allan`` stage).

Which data: by default the whole recording, which must then be static (a segment detection
with the ``allan_static`` protocol finds no motion; otherwise the error names the first motion
and the longest rest). ``--longest-rest`` uses the longest still segment instead (the initial
rest of a calibration session), detected with ``--protocol`` (default ``allan_static``).

Output: a table per sensor (value, se, unit of every term and axis, and the notes that say
which terms the record cannot resolve and how long a record would); ``--json`` one JSON
document on stdout (``file``, ``sample_rate_hz``, ``rest``, ``terms``: the rows of
:func:`strapcal.noise.measure.term_rows`, ``noise_model``, ``curves``: the Allan deviation of
each axis with its 68 % bounds, ``warnings``); ``-o FILE`` the noise-model file (:mod:`strapcal.noise.model`), written
atomically. A sensor-model file with a ``noise:`` section (datasheet values) is compared with
the measurement: a white noise density off by more than a factor of 3 is a warning on stderr.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Any

import typer

from strapcal.cli._common import fail, help_text

__all__ = ["register"]

_NOISE_DOC = """Measure the noise model of a static recording: Allan deviation of every axis.

Fits the white noise density N, the bias instability B with its tau and the random walk K of
each accelerometer and gyro axis (overlapping Allan deviation, confidence intervals from its
equivalent degrees of freedom), each with a standard error, or a note saying why the record
cannot resolve it and how long a record would. Units are SI, the gyro in rad/s (Kalibr's).

The whole recording is used and must be static (record it with the allan_static protocol:
strapcal protocols show allan_static). For a calibration recording, --longest-rest uses its
longest still part (e.g. the initial rest).

Raw counts need --sensor-model (the noise in SI needs the scale). -o FILE writes the
noise-model file that export --format kalibr --noise FILE reads.

Examples:
$ strapcal noise rest.csv --sample-rate 100
$ strapcal noise rest.parquet --sensor-model mpu6050 -o noise.yaml
$ strapcal noise session.csv --longest-rest --protocol ferraris --sample-rate 102.4 --json
$ strapcal noise flight.ulg --longest-rest
"""

_WHAT = {"acc": "accelerometer", "gyr": "gyro"}
_LABEL = {
    "noise_density": "N white",
    "bias_instability": "B instab.",
    "bias_instability_tau_s": "tau of B",
    "random_walk": "K walk",
}


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.4g}"


def _print_table(doc: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    rest = doc["rest"]
    console.print(
        f"{doc['file']}: {rest['source']}, t = {rest['t_start']:.6g} .. {rest['t_end']:.6g} s, "
        f"{rest['n']} samples at {doc['sample_rate_hz']:.6g} Hz",
        markup=False,
    )
    rows = doc["terms"]
    for sensor in ("acc", "gyr"):
        table = Table(title=f"{_WHAT[sensor]} noise")
        for col in ("term", "x", "y", "z", "triad", "unit"):
            table.add_column(col)
        notes: list[str] = []
        for term in _LABEL:
            by = {r["axis"]: r for r in rows if r["sensor"] == sensor and r["term"] == term}

            def cell(axis: str, by: dict[str, Any] = by) -> str:
                r = by[axis]
                if r["value"] is None:
                    return "-"
                se = f" +- {r['se']:.2g}" if r["se"] is not None else ""
                return f"{r['value']:.4g}{se}"

            table.add_row(
                _LABEL[term], *(cell(a) for a in ("x", "y", "z", "triad")), by["x"]["uom"]
            )
            for axis in ("x", "y", "z"):
                note = by[axis]["note"]
                if note and by[axis]["value"] is None:
                    notes.append(f"{sensor}_{axis} {term}: {note}")
        console.print(table)
        for note in notes:
            console.print(f"  note: {note}", markup=False)


def _read(
    file: Path,
    *,
    fmt: str | None,
    gyro_file: Path | None,
    sections: Path | None,
    topic: str | None,
    instance: int | None,
    sample_rate: float | None,
    time_unit: str | None,
    model: Any,
    raw_units: dict[str, str] | None,
) -> tuple[Any, float, dict[str, str]]:
    """The recording's samples, its rate and its raw units (as ``strapcal calibrate`` reads a
    recording: a log's own units, else the sensor model's, else ``--raw-units`` or SI)."""
    from strapcal.errors import ConfigError
    from strapcal.ingest.readers import model_options
    from strapcal.ingest.recording import LOG_FORMATS, guess_format, read_recording

    if model is not None and raw_units is not None:
        raise ConfigError("give either --sensor-model or --raw-units, not both")
    try:
        is_log = (fmt or guess_format(file, gyro_file=gyro_file)) in LOG_FORMATS
    except ConfigError:
        is_log = False
    declared = model is not None or raw_units is not None
    if model is not None:
        units = {"acc": model.acc.raw_unit, "gyr": model.gyr.raw_unit}
    else:
        units = dict(raw_units or {"acc": "m/s^2", "gyr": "deg/s"})
    got = read_recording(
        file,
        fmt=fmt,
        gyro_file=gyro_file,
        sections=sections,
        time_unit=time_unit,
        sample_rate_hz=sample_rate,
        acc_unit=None if is_log and not declared else units["acc"],
        gyr_unit=None if is_log and not declared else units["gyr"],
        topic=topic,
        instance=instance,
        extra=None if is_log else model_options(model, raw_units=units),
    )
    if is_log and not declared:
        units.update({k: got.raw_units[k] for k in ("acc", "gyr")})
    return got.samples.sort("t"), float(got.sample_rate_hz), units


def noise_cmd(
    file: Annotated[
        Path,
        typer.Argument(
            help="The static recording: CSV or Parquet (columns t, acc_x..z, gyr_x..z found by "
            "name), an imucal file, the accelerometer file of an imu_tk pair, a PX4 .ulg, an "
            "ArduPilot DataFlash .bin or a ROS bag."
        ),
    ],
    longest_rest: Annotated[
        bool,
        typer.Option(
            "--longest-rest",
            help="Use the recording's longest still segment (e.g. a calibration session's "
            "initial rest) instead of the whole recording.",
        ),
    ] = False,
    protocol: Annotated[
        str,
        typer.Option(
            "--protocol",
            metavar="PROTOCOL",
            help="Protocol the recording followed, for the segment detection (a shipped name "
            "or a YAML file).",
        ),
    ] = "allan_static",
    fmt: Annotated[
        str | None,
        typer.Option(
            "--format",
            metavar="FORMAT",
            help="csv, parquet, imucal, imu_tk, ulog, dataflash or rosbag (default: from the "
            "suffix).",
        ),
    ] = None,
    gyro_file: Annotated[
        Path | None,
        typer.Option("--gyro-file", metavar="FILE", help="The gyro file of an imu_tk pair."),
    ] = None,
    sections: Annotated[
        Path | None,
        typer.Option("--sections", metavar="FILE", help="imucal section list (JSON)."),
    ] = None,
    topic: Annotated[
        str | None,
        typer.Option("--topic", metavar="TOPIC", help="Log topic (ULog, DataFlash, ROS bag)."),
    ] = None,
    instance: Annotated[
        int | None,
        typer.Option("--instance", metavar="N", help="Sensor instance of a ULog or DataFlash log."),
    ] = None,
    sensor_model: Annotated[
        str | None,
        typer.Option(
            "--sensor-model",
            metavar="MODEL",
            help="Sensor model of raw readings: a shipped name or a sensor-model YAML file "
            "(default: SI units, or --raw-units).",
        ),
    ] = None,
    raw_units: Annotated[
        str | None,
        typer.Option(
            "--raw-units",
            metavar="UNITS",
            help="Raw units without a sensor model: acc=m/s^2|g,gyr=deg/s|rad/s (default "
            "acc=m/s^2,gyr=deg/s).",
        ),
    ] = None,
    sample_rate: Annotated[
        float | None,
        typer.Option(
            "--sample-rate", metavar="HZ", help="Sample rate, Hz (default: from the time column)."
        ),
    ] = None,
    time_unit: Annotated[
        str | None,
        typer.Option(
            "--time-unit", metavar="UNIT", help="Unit of the time column: s, ms, us, ns or index."
        ),
    ] = None,
    output: Annotated[
        Path | None,
        typer.Option("-o", "--output", metavar="FILE", help="Write the noise-model file (YAML)."),
    ] = None,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print one JSON document on stdout.")
    ] = False,
) -> None:
    """Measure the noise model of a static recording: Allan deviation of every axis."""
    from strapcal.errors import StrapcalError

    try:
        doc = _measure(
            file,
            longest_rest=longest_rest,
            protocol=protocol,
            fmt=fmt,
            gyro_file=gyro_file,
            sections=sections,
            topic=topic,
            instance=instance,
            sensor_model=sensor_model,
            raw_units=raw_units,
            sample_rate=sample_rate,
            time_unit=time_unit,
            output=output,
        )
    except StrapcalError as exc:
        fail(str(exc))
    for warning in doc["warnings"]:
        typer.echo(f"warning: {warning}", err=True)
    if as_json:
        typer.echo(json.dumps(doc, allow_nan=False))
    else:
        _print_table(doc)
    if output is not None:
        typer.echo(f"wrote {output}", err=True)


def _measure(
    file: Path,
    *,
    longest_rest: bool,
    protocol: str,
    fmt: str | None,
    gyro_file: Path | None,
    sections: Path | None,
    topic: str | None,
    instance: int | None,
    sensor_model: str | None,
    raw_units: str | None,
    sample_rate: float | None,
    time_unit: str | None,
    output: Path | None,
) -> dict[str, Any]:
    from strapcal.calfile import check_output_path, write_text_atomic
    from strapcal.calibration.core import session_conversions
    from strapcal.calibration.file import (
        detect_recording_segments,
        parse_raw_units,
        protocol_of,
    )
    from strapcal.errors import ConfigError
    from strapcal.noise.measure import (
        measure,
        rest_choice,
        si_channels,
        term_rows,
        white_noise_conflicts,
    )
    from strapcal.noise.model import dump_noise_model, sections_document
    from strapcal.sensors import resolve_sensor_model

    if sample_rate is not None and not (math.isfinite(sample_rate) and sample_rate > 0):
        raise ConfigError(f"--sample-rate must be a positive number of Hz, got {sample_rate}")
    if output is not None:
        check_output_path(output)
    model = None if sensor_model is None else resolve_sensor_model(sensor_model)
    units_in = parse_raw_units(raw_units) if raw_units is not None else None
    if units_in is not None and "counts" in units_in.values():
        raise ConfigError(
            "--raw-units ...=counts: the noise in SI units needs the counts' scale; give "
            "--sensor-model (a shipped name or a sensor-model YAML file)"
        )
    proto = protocol_of(protocol)
    samples, rate, units = _read(
        file,
        fmt=fmt,
        gyro_file=gyro_file,
        sections=sections,
        topic=topic,
        instance=instance,
        sample_rate=sample_rate,
        time_unit=time_unit,
        model=model,
        raw_units=units_in,
    )
    segments = detect_recording_segments(
        samples, protocol=proto, rate=rate, model=model, units=units
    )
    t = samples["t"].to_numpy()
    rest = rest_choice(t, segments, whole=not longest_rest, what=str(file))
    acc_c, gyr_c = session_conversions(
        model=model, acc_raw_unit=units["acc"], gyr_raw_unit=units["gyr"]
    )
    channels = si_channels(samples, {"acc": acc_c, "gyr": gyr_c}, what=str(file))
    m = measure(channels, rate, rest, what=str(file))
    if output is not None:
        write_text_atomic(output, dump_noise_model(m.model))
    doc = {
        "file": str(file),
        "sample_rate_hz": rate,
        "rest": {
            "source": rest.source,
            "t_start": rest.t_start,
            "t_end": rest.t_end,
            "n": rest.n,
        },
        "terms": [_finite(r) for r in term_rows(m)],
        "noise_model": sections_document(m.model),
        "curves": {
            f"{sensor}_{axis}": _curve(m.terms[sensor][k].curve)
            for sensor in ("acc", "gyr")
            for k, axis in enumerate("xyz")
        },
        "warnings": white_noise_conflicts(None if model is None else model.noise, m.model),
    }
    return doc


def _curve(curve: Any) -> dict[str, list[float | None]]:
    """An Allan curve as JSON lists (``taus`` s, ``adev`` and its 68 % bounds ``lo``/``hi`` in
    the model's units, ``edf``)."""
    return {
        name: [float(v) if math.isfinite(v) else None for v in getattr(curve, name)]
        for name in ("taus", "adev", "lo", "hi", "edf")
    }


def _finite(row: dict[str, Any]) -> dict[str, Any]:
    return {
        k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in row.items()
    }


def register(app: typer.Typer) -> None:
    """Add ``strapcal noise``."""
    app.command("noise", help=help_text(_NOISE_DOC))(noise_cmd)
