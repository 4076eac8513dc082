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

from strapcal.cli._common import fail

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
    project: Path | None = typer.Option(
        None, "--project", help="Project folder (default: current)."
    ),
) -> None:
    """Query the fleet registry: every calibration of every unit, with its provenance."""
    from strapcal.audit import query_registry

    try:
        reg = _outputs(project, "fleet.registry", "registry")
    except _errors() as exc:
        fail(str(exc))
    _print_frame(
        query_registry(reg, unit=unit, parameter=param, since=since, method=method), as_json
    )


def audit_cmd(
    unit: str | None = typer.Option(None, "--unit", help="Only this unit."),
    k: float = typer.Option(
        2.576, "--k", help="Sigma threshold of the history and thermal checks."
    ),
    robust_k: float = typer.Option(
        3.5, "--robust-k", help="Robust z threshold of the fleet check."
    ),
    temperature: float | None = typer.Option(
        None,
        "--temperature",
        help="Evaluate each unit's temperature model here (today's temperature).",
    ),
    flagged_only: bool = typer.Option(False, "--flagged", help="Only flagged rows."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON rows on stdout."),
    project: Path | None = typer.Option(
        None, "--project", help="Project folder (default: current)."
    ),
) -> None:
    """Flag units whose latest calibration drifted from their history, model or fleet."""
    import polars as pl

    from strapcal.audit import AuditParams, audit_fleet
    from strapcal.thermal import models_from_frame

    try:
        params = AuditParams(k=k, robust_k=robust_k)
    except ValueError as exc:
        fail(f"--k/--robust-k: {exc}")
    try:
        reg = _outputs(project, "fleet.registry", "registry")
        try:
            models = models_from_frame(_outputs(project, "thermal.fit", "thermal"))
        except _Missing:
            models = {}
    except _errors() as exc:
        fail(str(exc))
    result = audit_fleet(reg, params=params, thermal=models, temp_c=temperature)
    if unit is not None:
        result = result.filter(pl.col("unit") == unit)
    if flagged_only:
        result = result.filter(pl.col("flagged"))
    _print_frame(result, as_json)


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
    project: Path | None = typer.Option(
        None, "--project", help="Project folder (default: current)."
    ),
) -> None:
    """Export a unit's bias temperature model as autopilot parameters."""
    from strapcal.autopilot import ardupilot_params, px4_params
    from strapcal.thermal import models_from_frame

    if fmt not in ("px4", "ardupilot"):
        fail(f"--format {fmt!r}: use px4 or ardupilot")
    try:
        models = models_from_frame(_outputs(project, "thermal.fit", "thermal"))
        if unit not in models:
            raise _Missing(
                f"unit {unit!r} has no temperature model (units with one: {', '.join(sorted(models)) or 'none'})"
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

    atomic_write_bytes(output, text.encode())
    print(f"wrote {output}", file=sys.stderr)


def register(app: typer.Typer) -> None:
    """Add the fleet commands to ``app``."""
    app.command("registry")(registry_cmd)
    app.command("audit")(audit_cmd)
    app.command("export-thermal")(export_thermal_cmd)
