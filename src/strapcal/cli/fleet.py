"""Fleet commands: ``registry`` (query every calibration), ``audit`` (flag drift) and
``export-thermal`` (PX4 / ArduPilot temperature-compensation parameters).

They read the cached outputs of the project's ``fleet.registry``, ``thermal.fit`` and
``fleet.audit`` stages (run ``strapcal run`` first).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import typer

from strapcal.cli._common import PROJECT_HELP, check_lock, fail, help_text, os_error

__all__ = ["register"]


def _instance_frames(
    pipe: Any, stage_names: list[str], output: str, unit: str | None = None
) -> list[Any]:
    """The ``output`` table of every run instance of the named stages (of ``unit`` only, when
    given, for per-unit stages), in instance order."""
    import polars as pl

    from strapcal import api
    from strapcal.pipeline.lockfile import read_lock

    lock = read_lock(pipe.root).get("instances", {})
    frames = []
    for inst in sorted(lock):
        stage_name, _, inst_unit = inst.partition("@")
        if stage_name not in stage_names or (unit is not None and inst_unit not in ("", unit)):
            continue
        res = api.show(project=pipe, instance=inst, output=output)
        frames.append(pl.read_parquet(res.path))
    return frames


def _outputs(project: Path | None, uses: str, output: str) -> Any:
    """Stack the named output of every instance of the stage registered as ``uses``."""
    import polars as pl

    from strapcal import api

    pipe = api.load_project(project=project)
    names = [name for name, decl in pipe.stages.items() if decl.uses == uses]
    if not names:
        raise _Missing(
            f"{pipe.root / 'pipeline.yaml'}: no stage uses {uses!r}; add one to the pipeline"
        )
    frames = _instance_frames(pipe, names, output)
    if not frames:
        raise _Missing(
            f"stage {names[0]!r} ({uses}) has not been run yet: run 'strapcal run {names[0]}'"
        )
    return pl.concat(frames, how="diagonal_relaxed")


def _model_sessions(project: Path | None, unit: str) -> Any:
    """The SESSIONS rows of ``unit`` that the project's ``thermal.fit`` stage read (``None``
    when it reads none)."""
    import polars as pl

    from strapcal import api

    pipe = api.load_project(project=project)
    frames = []
    for decl in pipe.stages.values():
        if decl.uses != "thermal.fit":
            continue
        for dep in decl.deps:
            if dep.role == "sessions":
                frames += _instance_frames(pipe, [dep.stage], dep.output, unit)
    if not frames:
        return None
    sessions = pl.concat(frames, how="diagonal_relaxed")
    return sessions.filter(pl.col("unit") == unit) if "unit" in sessions.columns else sessions


class _Missing(Exception):
    pass


def _check_choice(frame: Any, column: str, value: str | None, option: str) -> None:
    """Refuse a filter value the registry does not hold (instead of printing nothing)."""
    if value is None or column not in frame.columns:
        return
    known = sorted({str(v) for v in frame[column].drop_nulls().to_list()})
    if value not in known:
        shown = ", ".join(known[:12]) + (", ..." if len(known) > 12 else "")
        fail(f"{option} {value!r}: not in the registry (it has: {shown or 'none'})")


def _audit_params(project: Path | None) -> Any:
    """The params of the project's ``fleet.audit`` stage (the defaults when it has none)."""
    from strapcal import api
    from strapcal.audit import AuditParams

    pipe = api.load_project(project=project)
    for decl in pipe.stages.values():
        if decl.uses == "fleet.audit":
            return decl.params
    return AuditParams()


def _errors() -> tuple[type[BaseException], ...]:
    from strapcal.errors import StrapcalError

    return (StrapcalError, _Missing)


def _print_frame(frame: Any, as_json: bool) -> None:
    if as_json:
        json.dump(frame.to_dicts(), sys.stdout, indent=2, default=str)
        sys.stdout.write("\n")
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(show_lines=False)
    for col in frame.columns:
        table.add_column(col)
    for row in frame.iter_rows():
        table.add_row(
            *("" if v is None else (f"{v:.6g}" if isinstance(v, float) else str(v)) for v in row)
        )
    Console(width=200).print(table)


def registry_cmd(
    unit: str | None = typer.Option(None, "--unit", help="Only this unit."),
    param: str | None = typer.Option(None, "--param", help="Only this parameter (e.g. b_x)."),
    since: str | None = typer.Option(
        None, "--since", help="Only sessions dated on or after (YYYY-MM-DD)."
    ),
    method: str | None = typer.Option(None, "--method", help="Only this method (e.g. triad_lm)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON rows on stdout."),
    project: Path | None = typer.Option(None, "--project", "-C", help=PROJECT_HELP),
) -> None:
    """Query the fleet registry: every calibration of every unit, with its provenance.

    Reads the cached output of the project's fleet.registry stage (run 'strapcal run' first).

    Examples:
    $ strapcal registry --unit sim-0001 --param b_x
    $ strapcal registry --method triad_lm --since 2026-01-01 --json
    """
    import datetime as _dt

    from strapcal.audit import query_registry

    if since is not None:
        try:
            _dt.date.fromisoformat(since)
        except ValueError:
            fail(f"--since {since!r} is not an ISO 8601 date (e.g. 2026-12-12)")
    check_lock(project)
    try:
        reg = _outputs(project, "fleet.registry", "registry")
    except _errors() as exc:
        fail(str(exc))
    _check_choice(reg, "unit", unit, "--unit")
    _check_choice(reg, "method", method, "--method")
    _check_choice(reg, "parameter", param, "--param")
    _print_frame(
        query_registry(reg, unit=unit, parameter=param, since=since, method=method), as_json
    )


_AUDIT_TABLE_COLUMNS = (
    "unit",
    "session",
    "sensor",
    "method",
    "parameter",
    "check",
    "value",
    "reference",
    "z",
    "family",
    "family_p_holm",
    "flagged",
    "reason",
)


def audit_cmd(
    unit: str | None = typer.Option(None, "--unit", help="Only this unit."),
    alpha: float | None = typer.Option(
        None,
        "--alpha",
        help="Per-unit false-alarm probability of the drift decision (default: the project's "
        "fleet.audit params, else 0.01).",
    ),
    robust_k: float | None = typer.Option(
        None,
        "--robust-k",
        help="Robust z threshold of the fleet check (default: the project's, else 3.5).",
    ),
    temperature: float | None = typer.Option(
        None,
        "--temperature",
        help="Compare each unit's latest calibration with the temperature model of its earlier "
        "sessions at this temperature (today's), instead of at the latest calibration's.",
    ),
    flagged_only: bool = typer.Option(False, "--flagged", help="Only flagged rows (units)."),
    units_only: bool = typer.Option(
        False, "--units", help="Only the per-unit verdicts, one row per unit."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print JSON rows on stdout."),
    project: Path | None = typer.Option(None, "--project", "-C", help=PROJECT_HELP),
) -> None:
    """Decide per unit whether its latest calibration drifted from its history or from the
    temperature model of its earlier sessions; also list the absolute-limit and fleet-outlier
    checks.

    A unit is flagged when one of its parameter families (biases, scale factors, misalignment,
    nonlinearity) moved: chi-square of the family's z, Holm over the unit's families, so at most
    alpha of the units that did not drift are flagged. The table shows the per-unit verdicts, then
    the per-parameter rows (--json: the rows, each with its unit's verdict in unit_drift and
    unit_p; --units: the verdicts only). The temperature model of the check is fitted to each
    unit's sessions before the latest one (the stored thermal.fit model contains the latest and
    is only quoted); it is not extrapolated beyond their temperatures (those rows say "not
    tested"). alpha, limits, methods, the history temperature tolerance and the model's highest
    order default to the params of the project's fleet.audit stage.

    Examples:
    $ strapcal audit --units
    $ strapcal audit --unit sim-0001 --alpha 0.001 --json
    """
    import polars as pl

    from strapcal.audit import AuditParams, audit_fleet, unit_verdicts
    from strapcal.thermal import models_from_frame

    check_lock(project)
    try:
        base = _audit_params(project)
    except _errors() as exc:
        fail(str(exc))
    try:
        params = AuditParams(
            alpha=base.alpha if alpha is None else alpha,
            robust_k=base.robust_k if robust_k is None else robust_k,
            abs_limits=dict(base.abs_limits),
            methods=tuple(base.methods),
            history_temp_tol_c=base.history_temp_tol_c,
            thermal_max_order=base.thermal_max_order,
        )
    except ValueError as exc:
        fail(f"--alpha/--robust-k: {exc}")
    try:
        reg = _outputs(project, "fleet.registry", "registry")
        try:
            models = models_from_frame(_outputs(project, "thermal.fit", "thermal"))
        except _Missing:
            models = {}
    except _errors() as exc:
        fail(str(exc))
    _check_choice(reg, "unit", unit, "--unit")
    result = audit_fleet(reg, params=params, thermal=models, temp_c=temperature)
    if unit is not None:
        result = result.filter(pl.col("unit") == unit)
    verdicts = unit_verdicts(result)
    if flagged_only:
        result = result.filter(pl.col("flagged"))
        verdicts = verdicts.filter(
            pl.col("drift") | (pl.col("limit_flags") > 0) | (pl.col("fleet_flags") > 0)
        )
    if units_only:
        _print_frame(verdicts, as_json)
        return
    if as_json:
        _print_frame(result, True)
        return
    if result.height == 0:
        n_units = reg["unit"].n_unique()
        by = ["unit", "sensor", "method", "parameter"]
        most = int(reg.group_by(by).len()["len"].max() or 0)  # type: ignore[arg-type]
        print(
            "no unit flagged"
            if flagged_only
            else "nothing to audit: no coefficient has earlier sessions, an absolute limit or a "
            f"fleet of 5 or more units to compare with (registry: {n_units} unit(s), at most "
            f"{most} calibration(s) of any coefficient); calibrate units again to build their "
            "history"
        )
        return
    _print_frame(verdicts.drop("families"), False)
    _print_frame(result.select([c for c in _AUDIT_TABLE_COLUMNS if c in result.columns]), False)


_UINT32_MAX = 2**32 - 1


def _parse_device_id(text: str) -> int:
    """``--device-id``: a decimal or ``0x`` hexadecimal unsigned 32-bit integer."""
    s = text.strip()
    try:
        value = int(s, 16) if s.lower().startswith("0x") else int(s, 10)
    except ValueError:
        fail(
            f"--device-id {text!r}: not an integer; give the sensor's PX4 device_id "
            "(decimal, e.g. 2490378, or hexadecimal, e.g. 0x26000a)"
        )
    if not 0 <= value <= _UINT32_MAX:
        fail(f"--device-id {text!r}: PX4 device ids are 0 .. {_UINT32_MAX} (unsigned 32-bit)")
    return value


def _session_device_id(sessions: Any, unit: str, instance: int) -> int:
    """The one non-zero ``device_id`` of the unit's sessions; exits with the reason otherwise."""
    ids: list[int] = []
    if sessions is not None and "device_id" in sessions.columns:
        ids = sorted({int(v) for v in sessions["device_id"].drop_nulls().to_list()})
    nonzero = [i for i in ids if i != 0]
    if len(nonzero) > 1:
        fail(
            f"unit {unit!r}: its sessions come from sensors with different device ids "
            f"({', '.join(str(i) for i in nonzero)}); give --device-id N for the one this file "
            "is for"
        )
    if not nonzero:
        why = "is 0" if ids else "is not known"
        fail(
            f"unit {unit!r}: the PX4 device_id of its sessions {why}, and PX4 applies "
            f"TC_A{instance}_*/TC_G{instance}_* only to the sensor whose device_id equals "
            f"TC_A{instance}_ID/TC_G{instance}_ID (an ID of 0 matches none); import the "
            "sensor's ULog (it keeps device_id), or give --device-id N (--device-id 0 writes "
            "a zero ID on purpose)"
        )
    return nonzero[0]


def _file_model(path: Path) -> tuple[Any, Any]:
    """``(calibration, thermal model)`` of a calibration file; exits when it has no model."""
    import polars as pl

    from strapcal.calfile import read_calibration
    from strapcal.thermal import THERMAL, models_from_frame

    try:
        cal = read_calibration(path)
    except _errors() as exc:
        fail(str(exc))
    doc = cal.temperature_model
    if doc is None:
        fail(
            f"{path}: the calibration of unit {cal.unit!r} (session {cal.session}, method "
            f"{cal.method}) has no temperature model: PX4 and ArduPilot compensate the bias "
            "as a polynomial in temperature, which needs calibrations at several temperatures "
            "(a project's thermal.fit stage); export the unit from its project instead"
        )
    try:
        (model,) = models_from_frame(pl.DataFrame(doc["rows"], schema=THERMAL)).values()
    except (ValueError, TypeError, KeyError, pl.exceptions.PolarsError) as exc:
        fail(f"{path}: temperature_model: not a table of thermal model rows ({exc})")
    return cal, model


def export_thermal_cmd(
    source: str = typer.Argument(
        ...,
        metavar="UNIT|FILE",
        help="The unit whose temperature model to export, or a calibration file "
        "(.json/.yaml) that holds one.",
    ),
    fmt: str = typer.Option(
        ..., "--format", help="px4 (TC_* parameters) or ardupilot (INS_TCALn_*)."
    ),
    instance: int | None = typer.Option(
        None,
        "--instance",
        metavar="N",
        help="Sensor instance: PX4 0-3 (default 0), ArduPilot IMU 1-3 (default 1).",
    ),
    device_id: str | None = typer.Option(
        None,
        "--device-id",
        metavar="N",
        help="PX4: the device_id of the accelerometer and gyro (TC_An_ID, TC_Gn_ID), decimal or "
        "0x hexadecimal. Default: the device_id of the unit's imported PX4 log; 0 writes a zero "
        "ID on purpose.",
    ),
    ardupilot_tref: str = typer.Option(
        "35",
        "--ardupilot-tref",
        metavar="35|midpoint",
        help="ArduPilot firmware convention of the reference temperature: 35 (current "
        "firmware, fixed 35 C) or midpoint (older firmware, the midpoint of TMIN and TMAX).",
    ),
    cal_temp: float | None = typer.Option(
        None,
        "--cal-temp",
        metavar="C",
        help="ArduPilot: the temperature at which the autopilot's own accelerometer and gyro "
        "offsets were calibrated (INS_ACCn_CALTEMP, INS_GYRn_CALTEMP). Default: the reference "
        "temperature, marked in the file as not measured.",
    ),
    output: Path | None = typer.Option(
        None, "-o", "--output", help="Write here instead of stdout."
    ),
    project: Path | None = typer.Option(None, "--project", "-C", help=PROJECT_HELP),
) -> None:
    """Export a unit's bias temperature model as autopilot parameters.

    PX4: a QGroundControl parameter file. TC_A0_ID and TC_G0_ID are the device_id of the
    imported log's sessions, or --device-id; PX4 applies the calibration only to the sensor with
    that id, so a missing or zero id is refused (--device-id 0 writes one on purpose).
    ArduPilot: a Mission Planner / MAVProxy .param file (NAME,VALUE lines) with INS_TCALn_* and
    INS_ACCn_CALTEMP/INS_GYRn_CALTEMP; the file says which firmware convention of the reference
    temperature it targets (--ardupilot-tref). A calibration without a temperature model is
    refused.

    Examples:
    $ strapcal export-thermal px4-0001 --format px4 -o px4-0001.params
    $ strapcal export-thermal sim-0001 --format px4 --device-id 2490378
    $ strapcal export-thermal sim-0001 --format ardupilot --instance 2 --cal-temp 24.5
    $ strapcal export-thermal unit.cal.json --format ardupilot --ardupilot-tref midpoint
    """
    from strapcal.autopilot import ARDUPILOT_TREFS, ardupilot_params, px4_params
    from strapcal.thermal import models_from_frame

    if fmt not in ("px4", "ardupilot"):
        fail(f"--format {fmt!r}: use px4 or ardupilot")
    if ardupilot_tref not in ARDUPILOT_TREFS:
        fail(
            f"--ardupilot-tref {ardupilot_tref!r}: use 35 (current ArduPilot firmware) or "
            "midpoint (older firmware)"
        )
    if fmt == "px4" and (ardupilot_tref != "35" or cal_temp is not None):
        fail("--ardupilot-tref and --cal-temp apply to --format ardupilot, not px4")
    if fmt == "ardupilot" and device_id is not None:
        fail("--device-id applies to --format px4 (ArduPilot's INS_TCALn_* have no device id)")
    chosen_id = None if device_id is None else _parse_device_id(device_id)
    if output is not None and output.is_dir():
        fail(f"--output {output}: is a directory; give a file name")
    if output is not None and not output.parent.is_dir():
        fail(f"--output {output}: folder {output.parent} does not exist; create it first")
    slot = (0 if fmt == "px4" else 1) if instance is None else instance
    as_file = Path(source).suffix.lower() in (".json", ".yaml", ".yml") or Path(source).is_file()
    file_id: int | None = None
    if as_file:
        cal, model = _file_model(Path(source))
        file_id = getattr(cal, "device_id", None)
    else:
        check_lock(project)
        try:
            models = models_from_frame(_outputs(project, "thermal.fit", "thermal"))
        except _errors() as exc:
            fail(str(exc))
        if source not in models:
            fail(
                f"unit {source!r} has no temperature model (units with one: "
                f"{', '.join(sorted(models)) or 'none'}); it needs sessions at several "
                "temperatures (--temperature-setpoint) and a 'strapcal run' of the thermal stage"
            )
        model = models[source]
    try:
        if fmt == "px4":
            if chosen_id is None:
                if as_file:
                    if not file_id:
                        fail(
                            f"{source}: the calibration file holds no PX4 device_id, and PX4 "
                            f"applies TC_A{slot}_*/TC_G{slot}_* only to the sensor whose "
                            "device_id matches; give --device-id N (--device-id 0 writes a "
                            "zero ID on purpose)"
                        )
                    chosen_id = int(file_id)
                else:
                    chosen_id = _session_device_id(_model_sessions(project, source), source, slot)
            text = px4_params(
                model,
                instance=slot,
                device_ids={"acc": chosen_id, "gyr": chosen_id},
                allow_zero_id=chosen_id == 0,
            )
        else:
            text = ardupilot_params(
                model,
                imu=slot,
                tref="midpoint" if ardupilot_tref == "midpoint" else "35",
                cal_temp=cal_temp,
            )
    except _errors() as exc:
        fail(str(exc))
    if output is None:
        sys.stdout.write(text)
        return
    from strapcal.pipeline.store import atomic_write_bytes

    try:
        atomic_write_bytes(output, text.encode())
    except OSError as exc:
        fail(f"--output: {os_error(exc, fallback=output)}", code=1)
    print(f"wrote {output}", file=sys.stderr)


def register(app: typer.Typer) -> None:
    """Add the fleet commands to ``app``."""
    app.command("registry", help=help_text(registry_cmd.__doc__))(registry_cmd)
    app.command("audit", help=help_text(audit_cmd.__doc__))(audit_cmd)
    app.command("export-thermal", help=help_text(export_thermal_cmd.__doc__))(export_thermal_cmd)
