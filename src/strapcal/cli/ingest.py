"""``strapcal import`` (raw recordings into datasets/<unit>/<session>/) and ``strapcal units``."""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Annotated, Any

import typer

from strapcal.cli._common import PROJECT_HELP, help_text

__all__ = ["register"]

TIME_UNITS = ("s", "ms", "us", "ns", "index")

_IMPORT_DOC = """Import a raw recording as datasets/UNIT/SESSION/ (samples.parquet + session.yaml).

The recording is checked (columns, units, sample rate, protocol) before anything is
written; the session folder appears whole or not at all.

Examples:
$ strapcal import rec.csv --format csv --unit imu-1 --session tilt-01 --protocol paper_tilt_sweep
$ strapcal import log.ulg --unit px4-1 --session bench --topic sensor_combined
$ strapcal import 00000042.BIN --format dataflash --instance 1 --unit ap-1 --session bench
$ strapcal import run.bag --topic /imu/data --unit cam-imu --session allan
$ strapcal import acc.txt --format imu_tk --gyro-file gyr.txt --sensor-model my_imu.yaml --unit u1 --session s1

Data in counts with no --sensor-model are recorded as "sensor_model: none": the conversion then
comes from the data, and no rails are assumed (give --bits with --signed/--unsigned for those).

The session's date is the recording's own: the log's start time (ULog and DataFlash with GPS
time, ROS bags), the file's modification date for files without a clock (said on stderr), else
"unknown"; --date overrides it. Logs keep the sensor's device_id (PX4 sensor_accel.device_id,
ArduPilot INS_ACC_ID) in session.yaml, or --device-id gives it.
"""


def _project_protocols(project: Path) -> dict[str, bytes]:
    folder = project / "protocols"
    if not folder.is_dir():
        return {}
    return {p.stem: p.read_bytes() for p in sorted(folder.glob("*.yaml")) if p.is_file()}


def _import(
    *,
    src: Path,
    fmt: str | None,
    unit: str,
    session: str,
    mapping: str | None,
    time_unit: str | None,
    sample_rate: float | None,
    sensor_model: str | None,
    acc_unit: str | None,
    gyr_unit: str | None,
    protocol: str | None,
    operator: str | None,
    notes: str | None,
    date: str | None,
    temperature_setpoint: float | None,
    gyro_file: Path | None,
    sections: Path | None,
    instance: int | None,
    allow_extra: bool,
    no_check_rate: bool,
    project: Path,
    force: bool,
    bits: int | None = None,
    signed: bool | None = None,
    interpolate_gyro: bool = False,
    topic: str | None = None,
    temperature_topic: str | None = None,
    device_id: str | None = None,
) -> tuple[Path, Any, list[str]]:
    from strapcal import ingest
    from strapcal.datasets import (
        NO_PROTOCOL,
        NO_SENSOR_MODEL,
        SAMPLES_FILE,
        SESSION_FILE,
        SessionMeta,
        check_raw_units,
        dump_session_yaml,
        sha256_bytes,
        validate_id,
    )
    from strapcal.errors import ConfigError
    from strapcal.ingest.session import (
        PROTOCOL_FILE,
        SENSOR_MODEL_FILE,
        load_session,
        resolve_protocol_yaml,
    )

    for value, what in ((unit, "unit id"), (session, "session id")):
        try:
            validate_id(value, what=what)
        except ValueError as exc:
            raise ConfigError(f"--{what.split()[0]}: {exc}") from None
    from strapcal.ingest.recording import FORMATS, INSTANCE_FORMATS, LOG_FORMATS, guess_format

    if fmt is not None and fmt not in FORMATS:
        raise ConfigError(f"--format {fmt!r} is not known; use one of {', '.join(FORMATS)}")
    dev_id = _device_id(device_id)
    if fmt is None:
        fmt = guess_format(src, gyro_file=gyro_file)
    misplaced = [
        opt
        for opt, value, formats in (
            ("--mapping", mapping, ("csv", "parquet")),
            ("--gyro-file", gyro_file, ("imu_tk",)),
            ("--sections", sections, ("imucal",)),
            ("--instance", instance, INSTANCE_FORMATS),
            ("--topic", topic, LOG_FORMATS),
            ("--temperature-topic", temperature_topic, ("rosbag",)),
            ("--interpolate-gyro", interpolate_gyro or None, ("imu_tk",)),
            ("--allow-extra", allow_extra or None, ("csv", "parquet")),
        )
        if value is not None and fmt not in formats
    ]
    if misplaced:
        raise ConfigError(f"{', '.join(misplaced)} does not apply to --format {fmt}")
    if time_unit is not None and time_unit not in TIME_UNITS:
        raise ConfigError(
            f"--time-unit: unknown time unit {time_unit!r}; use one of {', '.join(TIME_UNITS)}"
        )
    for opt, val in (
        ("--sample-rate", sample_rate),
        ("--temperature-setpoint", temperature_setpoint),
    ):
        if val is not None and not math.isfinite(val):
            raise ConfigError(f"{opt} {val!r} is not a finite number")
    if sample_rate is not None and not sample_rate > 0:
        raise ConfigError(f"--sample-rate {sample_rate!r}: give a positive rate in Hz")
    if date is not None:
        try:
            _dt.datetime.fromisoformat(date)
        except ValueError:
            raise ConfigError(
                f"--date {date!r} is not an ISO 8601 date (e.g. 2026-12-12)"
            ) from None
    _check_project(project, create=True)
    target = project / "datasets" / unit / session
    if target.exists() and not force:
        raise ConfigError(f"{target}: session already exists; use --force to replace it")
    model, model_file, model_spec = _sensor_model(sensor_model)
    acc_u = acc_unit or (model.acc.raw_unit if model else None)
    gyr_u = gyr_unit or (model.gyr.raw_unit if model else None)
    if bits is None and signed is not None:
        raise ConfigError("--signed/--unsigned go with --bits (the converter width)")
    extra: dict[str, Any] = {}
    if fmt in LOG_FORMATS:
        if bits is not None:
            raise ConfigError(
                f"--bits does not apply to --format {fmt} (its logs are in m/s^2 and rad/s)"
            )
        if temperature_topic is not None:
            extra["temperature_topic"] = temperature_topic
    else:
        default_u = {
            "csv": ("m/s^2", "deg/s"),
            "parquet": ("m/s^2", "deg/s"),
            "imu_tk": ("counts", "counts"),
            "imucal": (None, None),
        }[fmt]
        extra.update(
            ingest.model_options(
                model,
                raw_units={"acc": acc_u or default_u[0] or "", "gyr": gyr_u or default_u[1] or ""},
                bits=bits,
                signed=signed,
            )
        )
        if interpolate_gyro:
            extra["interpolate_gyro"] = True
    from strapcal.ingest.recording import read_recording, recording_date

    result = read_recording(
        src,
        fmt=fmt,
        gyro_file=gyro_file,
        sections=sections,
        mapping=ingest.parse_mapping(mapping) if mapping else None,
        time_unit=time_unit,
        sample_rate_hz=sample_rate,
        acc_unit=acc_u,
        gyr_unit=gyr_u,
        instance=instance,
        topic=topic,
        allow_extra=allow_extra,
        check_rate=not no_check_rate,
        extra=extra,
    )
    # never guess a model from the units: the reader's own (SI files), the declared one, or none
    if model_spec is None:
        model_spec = result.sensor_model or NO_SENSOR_MODEL
    raw_units = check_raw_units(
        result.raw_units, sensor_model=model_spec, source="import", model=model
    )
    warnings = list(result.warnings)
    if model is None and "counts" in (raw_units["acc"], raw_units["gyr"]):
        warnings.append(
            f"{src}: data in counts with no sensor model: the nominal conversion will come from "
            "the data; give --sensor-model NAME|FILE for its offsets, scales and rails"
        )
    protocol_file: bytes | None = None
    if protocol is None:
        protocol = "ferraris" if result.sections is not None else NO_PROTOCOL
    elif protocol.endswith((".yaml", ".yml")) and Path(protocol).is_file():
        from strapcal import protocols

        protocol_file = Path(protocol).read_bytes()
        protocol = protocols.parse(protocol_file.decode("utf-8"), source=protocol).name
    project_protocols = _project_protocols(project)
    resolve_protocol_yaml(
        protocol,
        session_protocol=protocol_file,
        project_protocols=project_protocols,
        source=f"datasets/{unit}/{session}",
    )
    from strapcal.pipeline.store import parquet_bytes

    files: dict[str, bytes] = {SAMPLES_FILE: parquet_bytes(result.samples)}
    if result.sections is not None:
        files["sections.json"] = (json.dumps(result.sections.to_dicts(), indent=1) + "\n").encode()
    if protocol_file is not None:
        files[PROTOCOL_FILE] = protocol_file
    if model_file is not None:
        files[SENSOR_MODEL_FILE] = model_file
    if date is not None:
        date_source = "given"
    else:
        date, date_source, date_note = recording_date(src, result)
        if date_note is not None:
            warnings.append(date_note)
    log_id = getattr(result, "device_id", None)
    if dev_id is not None and log_id is not None and dev_id != log_id:
        warnings.append(f"{src}: --device-id {dev_id} replaces the log's device_id {log_id}")
    temps = result.samples["temp_c"].drop_nulls()
    meta = SessionMeta(
        unit=unit,
        session=session,
        date=date,
        date_source=date_source,
        device_id=dev_id if dev_id is not None else log_id,
        sensor_temperature_c=round(float(temps.mean()), 3) if temps.len() else None,  # type: ignore[arg-type]
        sensor_model=model_spec,
        raw_units=raw_units,
        sample_rate_hz=result.sample_rate_hz,
        protocol=protocol,
        temperature_setpoint_c=temperature_setpoint,
        operator=operator,
        notes=notes,
        content_hashes={k: sha256_bytes(v) for k, v in sorted(files.items())},
    )
    files[SESSION_FILE] = dump_session_yaml(meta).encode()
    # what the pipeline will read must pass the ingest stage's own checks
    load_session(
        files,
        unit=unit,
        session=session,
        project_protocols=project_protocols,
        check_rate=not no_check_rate,
    )
    _write_atomic(target, files, force=force)
    return target, result, warnings


def _device_id(text: str | None) -> int | None:
    """``--device-id``: a non-negative integer, decimal or ``0x`` hexadecimal (PX4 prints its
    device ids both ways)."""
    from strapcal.errors import ConfigError

    if text is None:
        return None
    value = -1
    for base in (10, 0):
        try:
            value = int(text.strip(), base)
            break
        except ValueError:
            continue
    if value < 0:
        raise ConfigError(
            f"--device-id {text!r} is not a non-negative integer (e.g. 2424842 or 0x25000a: the "
            "sensor's device_id)"
        )
    return value


def _sensor_model(spec: str | None) -> tuple[Any, bytes | None, str | None]:
    """``--sensor-model``: ``(model, file bytes to copy into the session, session.yaml value)``.

    A shipped name stays a name; a file is validated and copied into the session folder as
    :data:`~strapcal.ingest.session.SENSOR_MODEL_FILE` (the dataset stays self-contained);
    ``none`` declares no model. Anything else is refused with the close names.
    """
    from strapcal.errors import ConfigError
    from strapcal.ingest.session import SENSOR_MODEL_FILE
    from strapcal.sensors import (
        NO_SENSOR_MODEL,
        get_sensor_model,
        is_model_file,
        parse_sensor_model,
    )

    if spec is None:
        return None, None, None
    if spec == NO_SENSOR_MODEL:
        return None, None, NO_SENSOR_MODEL
    if is_model_file(spec):
        path = Path(spec)
        if not path.is_file():
            what = "is a folder" if path.is_dir() else "no such file"
            raise ConfigError(f"--sensor-model {spec}: {what}; give a sensor-model .yaml file")
        data = path.read_bytes()
        return parse_sensor_model(data, source=spec), data, SENSOR_MODEL_FILE
    try:
        return get_sensor_model(spec), None, spec
    except ConfigError as exc:
        raise ConfigError(f"--sensor-model: {exc}, or 'none'") from None


def _check_project(project: Path, *, create: bool = False) -> None:
    """``--project`` must name an existing folder (with ``create``: or a new one in an existing
    folder), so that a mistyped path does not create a whole new tree."""
    from strapcal.errors import ConfigError

    if create and not project.exists() and project.absolute().parent.is_dir():
        return
    if not project.is_dir():
        what = "is not a folder" if project.exists() else "does not exist"
        raise ConfigError(
            f"--project {project}: {what}; give an existing project folder "
            "(create one with 'strapcal init DIR')"
        )


def _write_atomic(target: Path, files: dict[str, bytes], *, force: bool) -> None:
    """Write ``files`` into a hidden sibling folder, fsync, then rename it to ``target``."""
    unit_dir = target.parent
    created_unit = not unit_dir.exists()
    unit_dir.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=unit_dir))
    old: Path | None = None
    try:
        for name, data in files.items():
            path = tmp / name
            with open(path, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
        if target.exists():
            if not force:
                from strapcal.errors import ConfigError

                raise ConfigError(f"{target}: session already exists; use --force to replace it")
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=unit_dir))
            os.rename(target, old / "s")
        os.rename(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        if old is not None and (old / "s").exists() and not target.exists():
            os.rename(old / "s", target)
        if created_unit and unit_dir.exists() and not any(unit_dir.iterdir()):
            unit_dir.rmdir()
        raise
    finally:
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)


def list_units(project: Path) -> list[dict[str, Any]]:
    """One entry per unit: its sessions with protocol, date, samples and duration."""
    import polars as pl

    from strapcal.datasets import SAMPLES_FILE, SESSION_FILE, parse_session_yaml, scan_datasets
    from strapcal.errors import InputError

    _check_project(project)
    units: dict[str, list[dict[str, Any]]] = {}
    for unit, session, path in scan_datasets(project / "datasets"):
        meta = parse_session_yaml(
            (path / SESSION_FILE).read_bytes(),
            source=str(path / SESSION_FILE),
            expect_unit=unit,
            expect_session=session,
        )
        samples_path = path / SAMPLES_FILE
        try:
            stats = (
                pl.scan_parquet(samples_path)
                .select(pl.len().alias("n"), (pl.col("t").max() - pl.col("t").min()).alias("d"))
                .collect()
                .row(0)
            )
        except Exception as exc:
            first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            raise InputError(f"{samples_path}: cannot read ({first})") from None
        units.setdefault(unit, []).append(
            {
                "session": session,
                "protocol": meta.protocol,
                "date": meta.date,
                "sensor_model": meta.sensor_model,
                "sample_rate_hz": meta.sample_rate_hz,
                "samples": int(stats[0]),
                "duration_s": float(stats[1]) if stats[1] is not None else 0.0,
            }
        )
    return [{"unit": u, "sessions": s} for u, s in sorted(units.items())]


def register(app: typer.Typer) -> None:
    """Add ``import`` and ``units`` to the CLI."""

    @app.command("import", help=help_text(_IMPORT_DOC))
    def import_cmd(
        src: Annotated[Path, typer.Argument(help="The raw file (accelerometer file for imu_tk).")],
        unit: Annotated[str, typer.Option("--unit", help="Unit id (folder name).")],
        session: Annotated[str, typer.Option("--session", help="Session id (folder name).")],
        fmt: Annotated[
            str | None,
            typer.Option(
                "--format",
                help="Input format: csv, parquet, imucal, imu_tk, ulog, dataflash (ArduPilot "
                ".bin) or rosbag (ROS 1 .bag, ROS 2 .db3/.mcap or bag folder); default: from "
                "the suffix.",
            ),
        ] = None,
        mapping: Annotated[
            str | None,
            typer.Option(
                help="Column mapping target=column,... e.g. t=time,acc_x=ax (csv/parquet)."
            ),
        ] = None,
        time_unit: Annotated[
            str | None,
            typer.Option(
                help="Unit of the time column: s, ms, us, ns, or index (row number); default s."
            ),
        ] = None,
        sample_rate: Annotated[
            float | None, typer.Option(help="Declared sample rate, Hz (checked against t).")
        ] = None,
        sensor_model: Annotated[
            str | None,
            typer.Option(
                help="Sensor model: a shipped name (adxl202_adxrs150, mpu6050, consumer_u16, "
                "si, si_rad), a sensor-model .yaml file (copied into the session), or none."
            ),
        ] = None,
        acc_unit: Annotated[
            str | None,
            typer.Option(help="Raw accelerometer unit: duty_cycle, V, counts, m/s^2 or g."),
        ] = None,
        gyr_unit: Annotated[
            str | None, typer.Option(help="Raw gyro unit: V, counts, deg/s or rad/s.")
        ] = None,
        protocol: Annotated[
            str | None, typer.Option(help="Protocol name, or a protocol .yaml file to copy.")
        ] = None,
        operator: Annotated[
            str | None, typer.Option(help="Who recorded it (kept in session.yaml).")
        ] = None,
        notes: Annotated[str | None, typer.Option(help="Free notes kept in session.yaml.")] = None,
        date: Annotated[
            str | None,
            typer.Option(
                help="ISO date of the recording (default: the log's start time, a plain file's "
                "modification date, else unknown)."
            ),
        ] = None,
        temperature_setpoint: Annotated[
            float | None, typer.Option(help="Chamber set-point of the session, degC.")
        ] = None,
        gyro_file: Annotated[
            Path | None, typer.Option(help="imu_tk only: the gyro file (SRC is the acc file).")
        ] = None,
        sections: Annotated[
            Path | None, typer.Option(help="imucal only: the section list JSON.")
        ] = None,
        instance: Annotated[
            int | None,
            typer.Option(help="ulog and dataflash: which sensor (IMU) instance to read."),
        ] = None,
        topic: Annotated[
            str | None,
            typer.Option(
                help="Logs: the topic to read: ulog sensor_combined or sensor_accel (default: "
                "the one with more samples), dataflash IMU or IMT, rosbag the sensor_msgs/Imu "
                "topic (needed when the bag has several)."
            ),
        ] = None,
        temperature_topic: Annotated[
            str | None,
            typer.Option(
                help="rosbag: the sensor_msgs/Temperature topic (default: the only one, if any)."
            ),
        ] = None,
        device_id: Annotated[
            str | None,
            typer.Option(
                metavar="N",
                help="The sensor's device id (an integer; default: the one the log records).",
            ),
        ] = None,
        allow_extra: Annotated[
            bool, typer.Option("--allow-extra", help="Ignore unmapped columns (csv/parquet).")
        ] = False,
        bits: Annotated[
            int | None,
            typer.Option(help="Converter width of data in counts, for the rails check."),
        ] = None,
        signed: Annotated[
            bool | None,
            typer.Option("--signed/--unsigned", help="With --bits: how the counts are coded."),
        ] = None,
        interpolate_gyro: Annotated[
            bool,
            typer.Option(
                "--interpolate-gyro",
                help="imu_tk only: resample the gyro onto the accelerometer timestamps.",
            ),
        ] = False,
        no_check_rate: Annotated[
            bool,
            typer.Option("--no-check-rate", help="Accept a rate the timestamps contradict."),
        ] = False,
        project: Annotated[Path, typer.Option("--project", "-C", help=PROJECT_HELP)] = Path("."),
        force: Annotated[
            bool, typer.Option("--force", help="Replace an existing session.")
        ] = False,
    ) -> None:
        """Import a raw recording (the --help text is ``_IMPORT_DOC``)."""
        from strapcal.cli._common import fail
        from strapcal.errors import StrapcalError

        try:
            target, result, warnings = _import(
                src=src,
                fmt=fmt,
                unit=unit,
                session=session,
                mapping=mapping,
                time_unit=time_unit,
                sample_rate=sample_rate,
                sensor_model=sensor_model,
                acc_unit=acc_unit,
                gyr_unit=gyr_unit,
                protocol=protocol,
                operator=operator,
                notes=notes,
                date=date,
                temperature_setpoint=temperature_setpoint,
                gyro_file=gyro_file,
                sections=sections,
                instance=instance,
                allow_extra=allow_extra,
                no_check_rate=no_check_rate,
                project=project,
                force=force,
                bits=bits,
                signed=signed,
                interpolate_gyro=interpolate_gyro,
                topic=topic,
                temperature_topic=temperature_topic,
                device_id=device_id,
            )
        except StrapcalError as exc:
            fail(str(exc))
        except OSError as exc:
            fail(f"{exc.filename or src}: {exc.strerror or exc}")
        for w in warnings:
            print(f"warning: {w}", file=sys.stderr)
        n = result.samples.height
        print(
            f"imported {n} samples ({result.sample_rate_hz:.6g} Hz) into {target}",
            file=sys.stderr,
        )

    @app.command("units")
    def units_cmd(
        json_out: Annotated[bool, typer.Option("--json", help="Print JSON on stdout.")] = False,
        project: Annotated[Path, typer.Option("--project", "-C", help=PROJECT_HELP)] = Path("."),
    ) -> None:
        """List the units in datasets/ and their sessions."""
        from strapcal.cli._common import fail
        from strapcal.errors import StrapcalError

        try:
            units = list_units(project)
        except StrapcalError as exc:
            fail(str(exc))
        if json_out:
            print(json.dumps(units, indent=2))
            return
        if not units:
            print(f"no units in {project / 'datasets'}", file=sys.stderr)
            return
        header = f"{'unit':<16} {'session':<20} {'protocol':<18} {'date':<12} {'samples':>9} {'duration':>10}"
        print(header)
        for u in units:
            for s in u["sessions"]:
                print(
                    f"{u['unit']:<16} {s['session']:<20} {s['protocol']:<18} {s['date'][:10]:<12} "
                    f"{s['samples']:>9} {s['duration_s']:>9.1f}s"
                )
