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


def _outputs(project: Path | None, uses: str, output: str) -> Any:
    """Stack the named output of every instance of the stage registered as ``uses``."""
    import polars as pl

    from strapcal import api
    from strapcal.pipeline.lockfile import read_lock

    pipe = api.load_project(project=project)
    names = [name for name, decl in pipe.stages.items() if decl.uses == uses]
    if not names:
        raise _Missing(
            f"{pipe.root / 'pipeline.yaml'}: no stage uses {uses!r}; add one to the pipeline"
        )
    lock = read_lock(pipe.root).get("instances", {})
    frames = []
    for inst in sorted(lock):
        stage_name = inst.split("@", 1)[0]
        if stage_name not in names:
            continue
        res = api.show(project=pipe, instance=inst, output=output)
        frames.append(pl.read_parquet(res.path))
    if not frames:
        raise _Missing(
            f"stage {names[0]!r} ({uses}) has not been run yet: run 'strapcal run {names[0]}'"
        )
    return pl.concat(frames, how="diagonal_relaxed")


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


def export_thermal_cmd(
    unit: str = typer.Argument(..., help="The unit whose temperature model to export."),
    fmt: str = typer.Option(
        ..., "--format", help="px4 (TC_* parameters) or ardupilot (INS_TCALn_*)."
    ),
    instance: int | None = typer.Option(
        None,
        "--instance",
        help="Sensor instance: PX4 0-3 (default 0), ArduPilot IMU 1-3 (default 1).",
    ),
    output: Path | None = typer.Option(
        None, "-o", "--output", help="Write here instead of stdout."
    ),
    project: Path | None = typer.Option(None, "--project", "-C", help=PROJECT_HELP),
) -> None:
    """Export a unit's bias temperature model as autopilot parameters.

    Examples:
    $ strapcal export-thermal sim-0001 --format px4 -o sim-0001.params
    $ strapcal export-thermal sim-0001 --format ardupilot --instance 2
    """
    from strapcal.autopilot import ardupilot_params, px4_params
    from strapcal.thermal import models_from_frame

    if fmt not in ("px4", "ardupilot"):
        fail(f"--format {fmt!r}: use px4 or ardupilot")
    if output is not None and output.is_dir():
        fail(f"--output {output}: is a directory; give a file name")
    check_lock(project)
    try:
        models = models_from_frame(_outputs(project, "thermal.fit", "thermal"))
        if unit not in models:
            raise _Missing(
                f"unit {unit!r} has no temperature model (units with one: "
                f"{', '.join(sorted(models)) or 'none'}); it needs sessions at several "
                "temperatures (--temperature-setpoint) and a 'strapcal run' of the thermal stage"
            )
        model = models[unit]
        if fmt == "px4":
            text = px4_params(model, instance=0 if instance is None else instance)
        else:
            text = ardupilot_params(model, imu=1 if instance is None else instance)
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
