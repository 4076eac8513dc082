"""``strapcal simulate`` (a simulated fleet into a datasets folder) and ``strapcal protocols``."""

from __future__ import annotations

import contextlib
import json
import math
import shutil
import sys
import tempfile
import textwrap
from pathlib import Path
from typing import Annotated, Any

import typer

from strapcal.cli._common import fail, help_text

__all__ = ["register"]

_DEFAULT_PROTOCOLS = ["paper_tilt_sweep", "paper_rate_table", "eighteen_position", "eighteen_rate"]


def _load_protocol(name: str) -> Any:
    """A shipped protocol by name, or a user protocol file (``*.yaml``/``*.yml``)."""
    from strapcal import protocols

    if name.endswith((".yaml", ".yml")):
        return protocols.read(name)
    return protocols.get(name)


def _remove_if_empty(path: Path) -> None:
    with contextlib.suppress(OSError):
        path.rmdir()


def _parse_temperatures(text: str | None) -> list[float]:
    from strapcal.sim.session import check_temperature

    if not text:
        return []
    out: list[float] = []
    for part in text.split(","):
        part = part.strip()
        try:
            value = float(part)
        except ValueError:
            fail(f"--temperatures: {part!r} is not a number (give e.g. 10,25,40)")
        out.append(check_temperature(value, what="--temperatures"))
    if len(set(out)) != len(out):
        fail(f"--temperatures: {text!r} repeats a value")
    return out


def simulate_cmd(
    out_dir: Annotated[
        Path, typer.Argument(help="Datasets folder to write <unit>/<session>/ into.")
    ],
    preset: Annotated[
        str, typer.Option(help="Simulator preset: paper, consumer_mems or tactical.")
    ] = "paper",
    protocol: Annotated[
        list[str] | None,
        typer.Option(
            "--protocol",
            "-p",
            help="Protocol name or YAML file; repeat for several (one session each). "
            "Default: paper_tilt_sweep, paper_rate_table, eighteen_position, eighteen_rate.",
        ),
    ] = None,
    units: Annotated[int, typer.Option(help="Number of units (ids sim-0001, ...).")] = 1,
    seed: Annotated[int, typer.Option(help="Fleet seed (same seed, same data).")] = 7,
    sessions: Annotated[
        int, typer.Option(help="Sessions per protocol and temperature (ids get -s<k> when > 1).")
    ] = 1,
    sample_rate: Annotated[
        float | None, typer.Option("--sample-rate", help="Sample rate, Hz (default: the preset's).")
    ] = None,
    temperatures: Annotated[
        str | None,
        typer.Option(help="Comma-separated chamber temperatures, degC: one session each."),
    ] = None,
    mount_error: Annotated[
        float, typer.Option("--mount-error", help="RMS mount error of each pose, deg.")
    ] = 0.5,
    no_noise: Annotated[bool, typer.Option("--no-noise", help="Noise-free outputs.")] = False,
    g_sensitivity: Annotated[
        bool, typer.Option("--g-sensitivity", help="Apply the gyro g-sensitivity.")
    ] = False,
    force: Annotated[bool, typer.Option("--force", help="Overwrite existing sessions.")] = False,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print a JSON summary on stdout.")
    ] = False,
) -> None:
    """Simulate a fleet of units and write it in the datasets layout.

    Each unit gets true coefficients drawn from the preset; each session folder keeps them in
    truth.json, so fits can be checked against ground truth.

    Examples:
    $ strapcal simulate datasets --units 3
    $ strapcal simulate datasets -p eighteen_position --temperatures 10,25,40 --seed 1
    """
    from strapcal.errors import StrapcalError
    from strapcal.sim import (
        SimOptions,
        get_preset,
        plan_fleet,
        session_id,
        simulate_fleet,
        unit_ids,
    )
    from strapcal.sim.fleet import MAX_REPEATS, MAX_UNITS
    from strapcal.sim.io import install_dir, write_session

    stack = contextlib.ExitStack()
    from strapcal.sim.session import MAX_MOUNT_ERROR_DEG, check_sample_rate

    try:
        preset_obj = get_preset(preset)
        names = protocol or list(_DEFAULT_PROTOCOLS)
        if len(set(names)) != len(names):
            fail(f"--protocol lists a protocol twice: {names}")
        protos = [_load_protocol(n) for n in names]
        if not 1 <= units <= MAX_UNITS:
            fail(f"--units must be in [1, {MAX_UNITS}], got {units}")
        if not 1 <= sessions <= MAX_REPEATS:
            fail(f"--sessions must be in [1, {MAX_REPEATS}], got {sessions}")
        if sample_rate is not None:
            check_sample_rate(sample_rate, what="--sample-rate")
        if not (math.isfinite(mount_error) and 0 <= mount_error <= MAX_MOUNT_ERROR_DEG):
            fail(
                f"--mount-error must be a number of degrees in [0, {MAX_MOUNT_ERROR_DEG:g}], "
                f"got {mount_error}"
            )
        if out_dir.exists() and not out_dir.is_dir():
            fail(f"{out_dir}: is not a folder; give the datasets folder to write into")
        temps = _parse_temperatures(temperatures)
        options = SimOptions(
            noise=not no_noise, mount_error_deg=mount_error, g_sensitivity=g_sensitivity
        )
        ids = unit_ids(units)
        plan = plan_fleet(protos, units=ids, temperatures_c=temps, repeats=sessions)
        if not force:
            existing = [
                out_dir / u / session_id(p.name, t, repeat=r)
                for u, p, t, r in plan
                if (out_dir / u / session_id(p.name, t, repeat=r)).exists()
            ]
            if existing:
                more = f" and {len(existing) - 1} more" if len(existing) > 1 else ""
                fail(f"{existing[0]}{more} already exist(s); use --force to overwrite")
        fleet = simulate_fleet(
            preset_obj,
            protos,
            units=ids,
            seed=seed,
            sample_rate_hz=sample_rate,
            temperatures_c=temps,
            repeats=sessions,
            options=options,
        )
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        written: list[str] = []
        n_samples = 0
        console = Console(stderr=True)
        # Sessions are written into a hidden staging folder and moved into place only when all
        # of them are: a failure (a protocol too long for the rate, a full disk, Ctrl-C) leaves
        # the datasets folder as it was.
        if not out_dir.exists():
            out_dir.mkdir(parents=True)
            stack.callback(_remove_if_empty, out_dir)  # runs after the staging folder is gone
        stage = Path(tempfile.mkdtemp(prefix=".tmp-simulate-", dir=out_dir))
        stack.callback(shutil.rmtree, stage, ignore_errors=True)
        with Progress(
            TextColumn("[bold]simulate[/bold] {task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=console,
            disable=not console.is_terminal,
        ) as progress:
            task = progress.add_task(preset_obj.name, total=len(plan))
            for item in fleet:
                meta = item.session.meta
                progress.update(task, description=f"{meta.unit}/{meta.session}")
                staged = write_session(stage, item.session)
                written.append(str(staged.relative_to(stage)))
                n_samples += item.session.samples.height
                progress.advance(task)
        for rel in written:
            install_dir(stage / rel, out_dir / rel)
        stack.pop_all()
        shutil.rmtree(stage, ignore_errors=True)
    except StrapcalError as exc:
        stack.close()
        fail(str(exc))
    except BaseException:
        stack.close()
        raise
    summary = {
        "preset": preset_obj.name,
        "protocols": [p.name for p in protos],
        "units": len(ids),
        "sessions": len(written),
        "samples": n_samples,
        "out_dir": str(out_dir),
    }
    if as_json:
        print(json.dumps(summary, sort_keys=True))
    else:
        print(
            f"wrote {len(written)} sessions ({n_samples} samples) of {len(ids)} units to {out_dir}",
            file=sys.stderr,
        )


protocols_app = typer.Typer(
    help="List the shipped calibration protocols, show or validate one.",
    invoke_without_command=True,
    no_args_is_help=False,
)


@protocols_app.callback()
def protocols_list(
    ctx: typer.Context,
    as_json: Annotated[
        bool, typer.Option("--json", help="Machine-readable list on stdout.")
    ] = False,
) -> None:
    """List the shipped protocols (name, version, sensor, steps, nominal duration)."""
    if ctx.invoked_subcommand is not None:
        return
    from strapcal import protocols

    rows: list[dict[str, Any]] = []
    for name in protocols.names():
        p = protocols.get(name)
        rows.append(
            {
                "name": p.name,
                "version": p.version,
                "sensor": p.sensor,
                "steps": len(p.steps),
                "duration_s": sum(s.duration_s for s in p.steps),
                "description": p.description,
            }
        )
    if as_json:
        print(json.dumps(rows, sort_keys=True))
        return
    width = max(len(r["name"]) for r in rows)
    for r in rows:
        first = textwrap.shorten(r["description"].split(". ")[0].split(": ")[0], width=64)
        print(
            f"{r['name']:<{width}}  v{r['version']}  {r['sensor']:<4}  {r['steps']:>4} steps  "
            f"{r['duration_s']:>7.0f} s  {first}"
        )


@protocols_app.command("show")
def protocols_show(
    name: Annotated[str, typer.Argument(help="Shipped protocol name, or a protocol YAML file.")],
) -> None:
    """Print a protocol's canonical YAML (generators expanded); validates user files."""
    from strapcal import protocols
    from strapcal.errors import StrapcalError

    try:
        p = _load_protocol(name)
    except StrapcalError as exc:
        fail(str(exc))
    sys.stdout.write(protocols.dump(p))


def register(app: typer.Typer) -> None:
    """Add ``simulate`` and ``protocols`` to the ``strapcal`` command line."""
    app.command("simulate", help=help_text(simulate_cmd.__doc__))(simulate_cmd)
    app.add_typer(protocols_app, name="protocols")
