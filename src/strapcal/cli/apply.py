"""Commands ``apply``, ``export`` and ``import-cal``: use and exchange calibration files.

``strapcal apply CAL RAW -o OUT``
    Calibrate raw samples (SAMPLES Parquet or CSV with ``acc_x..gyr_z``); the raw units and
    sensor model come from ``session.yaml`` beside RAW or from ``--acc-unit``/``--gyr-unit``/
    ``--sensor-model``, and must match the calibration.
``strapcal export CAL --format imucal|kalibr|strapcal|yaml -o OUT``
    Write the calibration in another format (Kalibr needs ``--rate``).
``strapcal import-cal FILE --unit U --session S --sensor-model M -o OUT``
    Convert an imucal JSON calibration into a strapcal calibration file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from strapcal.cli._common import fail

__all__ = ["register"]


def _read_samples(path: Path):  # type: ignore[no-untyped-def]
    import polars as pl

    from strapcal.errors import InputError

    if not path.is_file():
        raise InputError(f"{path}: no such samples file")
    if path.suffix.lower() == ".csv":
        return pl.read_csv(path)
    try:
        return pl.read_parquet(path)
    except Exception as exc:  # noqa: BLE001 - polars raises several error types
        raise InputError(f"{path}: not a Parquet samples file ({type(exc).__name__})") from None


def apply_cmd(
    cal: Annotated[Path, typer.Argument(help="strapcal calibration file (.json/.yaml)")],
    raw: Annotated[Path, typer.Argument(help="raw samples (.parquet or .csv, SAMPLES columns)")],
    out: Annotated[Path, typer.Option("-o", "--out", help="output file (.parquet or .csv)")],
    acc_unit: Annotated[str | None, typer.Option(help="raw accelerometer unit of RAW")] = None,
    gyr_unit: Annotated[str | None, typer.Option(help="raw gyro unit of RAW")] = None,
    sensor_model: Annotated[str | None, typer.Option(help="sensor model of RAW")] = None,
) -> None:
    """Apply a calibration to raw samples: calibrated acc in m/s^2 and gyr in deg/s."""
    from strapcal.apply import apply_calibration
    from strapcal.calfile import read_calibration
    from strapcal.datasets import parse_session_yaml
    from strapcal.errors import StrapcalError

    try:
        c = read_calibration(cal)
        meta_file = raw.parent / "session.yaml"
        if (acc_unit is None or gyr_unit is None) and meta_file.is_file():
            meta = parse_session_yaml(meta_file.read_bytes(), source=str(meta_file))
            acc_unit = acc_unit or meta.raw_units.get("acc")
            gyr_unit = gyr_unit or meta.raw_units.get("gyr")
            sensor_model = sensor_model or meta.sensor_model
        if acc_unit is None or gyr_unit is None:
            fail(
                f"{raw}: raw units unknown; pass --acc-unit and --gyr-unit or put a "
                "session.yaml beside it"
            )
        samples = _read_samples(raw)
        result = apply_calibration(
            c, samples, acc_raw_unit=acc_unit, gyr_raw_unit=gyr_unit, sensor_model=sensor_model
        )
    except StrapcalError as exc:
        fail(str(exc))
    tmp = out.with_name(f".{out.name}.tmp")
    if out.suffix.lower() == ".csv":
        result.write_csv(tmp)
    else:
        result.write_parquet(tmp)
    tmp.replace(out)


def export_cmd(
    cal: Annotated[Path, typer.Argument(help="strapcal calibration file")],
    fmt: Annotated[str, typer.Option("--format", help="imucal | kalibr | strapcal | yaml")],
    out: Annotated[Path, typer.Option("-o", "--out", help="output file")],
    rate: Annotated[float | None, typer.Option(help="IMU rate [Hz] (kalibr)")] = None,
    rostopic: Annotated[str, typer.Option(help="IMU topic (kalibr)")] = "/imu0",
) -> None:
    """Export a calibration as imucal JSON, Kalibr imu.yaml, or strapcal JSON/YAML."""
    from strapcal.calfile import (
        dumps_calibration,
        read_calibration,
        to_imucal_json,
        to_kalibr_yaml,
        write_text_atomic,
    )
    from strapcal.errors import StrapcalError

    try:
        c = read_calibration(cal)
        if fmt == "imucal":
            text = to_imucal_json(c)
        elif fmt == "kalibr":
            if rate is None:
                fail("kalibr export needs --rate (the IMU sample rate in Hz)")
            text = to_kalibr_yaml(c, rate_hz=rate, rostopic=rostopic)
        elif fmt in ("strapcal", "json"):
            text = dumps_calibration(c)
        elif fmt == "yaml":
            text = dumps_calibration(c, fmt="yaml")
        else:
            fail(f"--format {fmt!r}: use imucal, kalibr, strapcal or yaml")
    except StrapcalError as exc:
        fail(str(exc))
    write_text_atomic(out, text)


def import_cmd(
    src: Annotated[Path, typer.Argument(help="imucal calibration JSON")],
    unit: Annotated[str, typer.Option(help="unit id")],
    session: Annotated[str, typer.Option(help="session id the calibration was made from")],
    sensor_model: Annotated[str, typer.Option(help="sensor model, e.g. si, mpu6050")],
    out: Annotated[Path, typer.Option("-o", "--out", help="strapcal calibration file to write")],
) -> None:
    """Convert an imucal JSON calibration into a strapcal calibration file."""
    from strapcal import __version__
    from strapcal.calfile import dumps_calibration, from_imucal_json, write_text_atomic
    from strapcal.datasets import sha256_bytes
    from strapcal.errors import StrapcalError

    try:
        if not src.is_file():
            fail(f"{src}: no such file")
        data = src.read_bytes()
        c = from_imucal_json(
            data.decode("utf-8"),
            unit=unit,
            session=session,
            sensor_model=sensor_model,
            source=str(src),
        )
        from dataclasses import replace

        c = replace(c, tool_version=__version__, input_hashes={src.name: sha256_bytes(data)})
    except (StrapcalError, UnicodeDecodeError) as exc:
        fail(str(exc))
    fmt = "yaml" if out.suffix.lower() in (".yaml", ".yml") else "json"
    write_text_atomic(out, dumps_calibration(c, fmt=fmt))  # type: ignore[arg-type]


def register(app: typer.Typer) -> None:
    """Add ``apply``, ``export`` and ``import-cal``."""
    app.command("apply")(apply_cmd)
    app.command("export")(export_cmd)
    app.command("import-cal")(import_cmd)
