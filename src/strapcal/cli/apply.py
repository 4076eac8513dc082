"""Commands ``apply``, ``export`` and ``import-cal``: use and exchange calibration files.

``strapcal apply CAL RAW -o OUT``
    Calibrate raw samples (SAMPLES Parquet or CSV with ``acc_x..gyr_z``); the unit, raw units
    and sensor model come from ``--unit``/``--acc-unit``/``--gyr-unit``/``--sensor-model``, a
    ``session.yaml`` beside RAW, or RAW's ``unit`` column, and must match the calibration
    (otherwise nothing is written).
``strapcal export CAL|UNIT --format imucal|kalibr|strapcal|yaml -o OUT``
    Write the calibration in another format (Kalibr needs ``--rate``, and a noise model:
    ``--noise FILE`` from ``strapcal noise -o``, the unit's measured noise, or ``--assume-noise``). ``UNIT`` reads the unit's calibration file the project's
    ``calibration.file`` stage wrote (``-C PROJECT``).
``strapcal import-cal FILE --unit U --session S --sensor-model M -o OUT``
    Convert an imucal JSON calibration into a strapcal calibration file.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from strapcal.cli._common import PROJECT_HELP, fail, os_error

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
    cal: Annotated[
        Path, typer.Argument(metavar="CAL", help="strapcal calibration file (.json/.yaml)")
    ],
    raw: Annotated[
        Path,
        typer.Argument(metavar="RAW", help="raw samples (.parquet or .csv, SAMPLES columns)"),
    ],
    out: Annotated[
        Path, typer.Option("-o", "--out", metavar="FILE", help="output file (.parquet or .csv)")
    ],
    acc_unit: Annotated[
        str | None, typer.Option(metavar="UNIT", help="raw accelerometer unit of RAW")
    ] = None,
    gyr_unit: Annotated[
        str | None, typer.Option(metavar="UNIT", help="raw gyro unit of RAW")
    ] = None,
    sensor_model: Annotated[
        str | None, typer.Option(metavar="NAME", help="sensor model of RAW")
    ] = None,
    unit: Annotated[
        str | None,
        typer.Option(
            "--unit",
            metavar="NAME",
            help="unit that recorded RAW (default: its session.yaml or unit column); it must be "
            "the calibration's",
        ),
    ] = None,
    force_unit: Annotated[
        bool,
        typer.Option(
            "--force-unit",
            help="apply although RAW is of another unit (a sibling unit, a fleet's mean "
            "calibration); the sensor model and raw units must still match",
        ),
    ] = False,
) -> None:
    """Apply a calibration to raw samples: calibrated acc in m/s^2 and gyr in deg/s.

    The recording must be of the calibration's unit, sensor model and raw units (from --unit and
    the other options, a session.yaml beside RAW, or RAW's unit column); otherwise nothing is
    written. --force-unit applies it to another unit's recording on purpose.
    """
    from strapcal.apply import apply_calibration
    from strapcal.calfile import check_output_path, read_calibration
    from strapcal.datasets import parse_session_yaml
    from strapcal.errors import InputError, StrapcalError

    try:
        check_output_path(out)
        c = read_calibration(cal)
        meta_file = raw.parent / "session.yaml"
        if meta_file.is_file():
            meta = parse_session_yaml(meta_file.read_bytes(), source=str(meta_file))
            acc_unit = acc_unit or meta.raw_units.get("acc")
            gyr_unit = gyr_unit or meta.raw_units.get("gyr")
            sensor_model = sensor_model or meta.sensor_model
            unit = unit or meta.unit
        if acc_unit is None or gyr_unit is None:
            fail(
                f"{raw}: raw units unknown; pass --acc-unit and --gyr-unit or put a "
                "session.yaml beside it"
            )
        samples = _read_samples(raw)
        if unit is None and "unit" not in samples.columns and not force_unit:
            raise InputError(
                f"{raw}: the unit that recorded it is unknown; pass --unit (the calibration is "
                f"for unit {c.unit!r})"
            )
        result = apply_calibration(
            c,
            samples,
            acc_raw_unit=acc_unit,
            gyr_raw_unit=gyr_unit,
            sensor_model=sensor_model,
            unit=unit,
            force_unit=force_unit,
        )
        if force_unit and (unit or c.unit) != c.unit:
            print(
                f"note: applied unit {c.unit!r}'s calibration to a recording of unit {unit!r} "
                "(--force-unit)",
                file=sys.stderr,
            )
    except StrapcalError as exc:
        fail(str(exc))
    tmp = out.with_name(f".{out.name}.tmp")
    try:
        if out.suffix.lower() == ".csv":
            result.write_csv(tmp)
        else:
            result.write_parquet(tmp)
        tmp.replace(out)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        fail(os_error(exc, fallback=out))


#: The registered name of the stage whose output ``export UNIT`` reads.
CALIBRATION_STAGE = "calibration.file"


def _project_calibration(unit: str, project: Path | None) -> tuple[str, str]:
    """``(text, source)`` of ``unit``'s calibration file written by the project's pipeline."""
    from strapcal import api
    from strapcal.errors import ConfigError

    root = Path(".") if project is None else project
    if not (root / "pipeline.yaml").is_file():
        raise ConfigError(
            f"{unit}: no such calibration file, and {root.resolve()} is not a project (no "
            "pipeline.yaml); give a file or -C PROJECT"
        )
    pipe = api.load_project(project=root)
    names = [n for n, d in pipe.stages.items() if d.uses == CALIBRATION_STAGE]
    if not names:
        raise ConfigError(
            f"{pipe.root / 'pipeline.yaml'}: no stage uses {CALIBRATION_STAGE!r}, so the project "
            "writes no calibration files; add one (see 'strapcal stages')"
        )
    if unit not in pipe.units:
        raise ConfigError(
            f"{unit}: neither a calibration file nor a unit of the project "
            f"(units: {', '.join(pipe.units[:8])}{', ...' if len(pipe.units) > 8 else ''})"
        )
    res = api.show(project=pipe, instance=f"{names[0]}@{unit}", output="calibration")
    return Path(res.path).read_text(encoding="utf-8"), f"{names[0]}@{unit}"


def export_cmd(
    cal: Annotated[
        str,
        typer.Argument(
            metavar="CAL|UNIT",
            help="strapcal calibration file, or a unit of the project (its calibration.file "
            "output, e.g. reports/UNIT.cal.json)",
        ),
    ],
    fmt: Annotated[
        str, typer.Option("--format", metavar="FORMAT", help="imucal | kalibr | strapcal | yaml")
    ],
    out: Annotated[Path, typer.Option("-o", "--out", metavar="FILE", help="output file")],
    rate: Annotated[float | None, typer.Option(metavar="HZ", help="IMU rate [Hz] (kalibr)")] = None,
    rostopic: Annotated[str, typer.Option(metavar="TOPIC", help="IMU topic (kalibr)")] = "/imu0",
    assume_noise: Annotated[
        bool,
        typer.Option(
            "--assume-noise",
            help="kalibr without a measured noise model: write Kalibr's example values, marked "
            "as assumed in the file",
        ),
    ] = False,
    noise: Annotated[
        Path | None,
        typer.Option(
            "--noise",
            metavar="FILE",
            help="kalibr: noise densities and random walks from this noise-model file "
            "(strapcal noise -o FILE)",
        ),
    ] = None,
    project: Annotated[
        Path | None, typer.Option("--project", "-C", metavar="DIR", help=PROJECT_HELP)
    ] = None,
) -> None:
    """Export a calibration as imucal JSON, Kalibr imu.yaml, or strapcal JSON/YAML.

    Kalibr noise densities and random walks come from --noise FILE (strapcal noise -o FILE) or
    the unit's measured noise; without them the export is refused unless --assume-noise.
    """
    from strapcal.calfile import (
        check_output_path,
        dumps_calibration,
        loads_calibration,
        read_calibration,
        to_imucal_json,
        to_kalibr_yaml,
        write_text_atomic,
    )
    from strapcal.errors import StrapcalError

    try:
        check_output_path(out)
        if fmt not in ("imucal", "kalibr", "strapcal", "json", "yaml"):
            fail(f"--format {fmt!r}: use imucal, kalibr, strapcal or yaml")
        if noise is not None and fmt != "kalibr":
            fail(f"--noise is the noise model of a kalibr export; it does not apply to {fmt}")
        if Path(cal).is_file():
            c = read_calibration(cal)
        else:
            text, source = _project_calibration(cal, project)
            c = loads_calibration(text, source=source)
        if fmt == "imucal":
            text = to_imucal_json(c)
        elif fmt == "kalibr":
            if rate is None:
                fail("kalibr export needs --rate (the IMU sample rate in Hz)")
            from strapcal.noise.model import load_noise_model

            text = to_kalibr_yaml(
                c,
                rate_hz=rate,
                rostopic=rostopic,
                assume_noise=assume_noise,
                noise_model=None if noise is None else load_noise_model(noise),
                noise_source="" if noise is None else str(noise),
            )
        elif fmt in ("strapcal", "json"):
            text = dumps_calibration(c)
        else:
            text = dumps_calibration(c, fmt="yaml")
        write_text_atomic(out, text)
    except StrapcalError as exc:
        fail(str(exc))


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
