"""Engine verbs: ``init``, ``run``, ``status``, ``verify``, ``dag``, ``show``, ``gc``, ``params diff``,
``metrics diff``. Thin wrappers over :mod:`strapcal.api`; progress on stderr, ``--json`` on stdout."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path
from typing import Any

import typer

from strapcal.cli._common import (
    PROJECT_HELP,
    check_lock,
    fail,
    help_text,
    install,
    one_line,
    os_error,
)

__all__ = ["register"]

_PROJECT = typer.Option(None, "--project", "-C", help=PROJECT_HELP)


def _api() -> Any:
    import strapcal.api as api

    return api


def _errors() -> tuple[type[BaseException], ...]:
    from strapcal.errors import StrapcalError

    return (StrapcalError,)


def _check_writable(project: Path | None) -> Any:
    """Refuse to start a run whose results could not be stored or published.

    A run writes ``stages/``, ``.strapcal/``, ``pipeline.lock`` and each stage's ``publish:``
    paths (``reports/...``); finding a read-only or non-folder there only after the work is done
    would waste it, so each folder (or its nearest existing parent) is checked first.
    """
    import os

    api = _api()
    try:
        pipe = api.load_project(project=project)
    except _errors():
        return None  # the run itself reports the configuration error
    root = Path(pipe.root)
    folders = {root, root / "stages", root / ".strapcal"}
    for decl in pipe.stages.values():
        for template in decl.publish.values():
            folders.add((root / template.replace("{unit}", "x")).parent)
    for folder in sorted(folders):
        probe = folder
        while not probe.exists() and probe != probe.parent:
            probe = probe.parent
        rel = os.path.relpath(folder, root) if folder != root else str(root)
        if not probe.is_dir():
            fail(f"{rel}: {probe} is not a folder; move it away so results can be written there")
        if not os.access(probe, os.W_OK | os.X_OK):
            fail(f"{rel}: folder {probe} is not writable; fix its permissions (chmod u+w)")
    return pipe  # loaded once: the run reuses it


def _emit_json(data: Any) -> None:
    sys.stdout.write(json.dumps(data, indent=2, sort_keys=True, default=str) + "\n")


def _table(headers: list[str], rows: list[list[str]]) -> None:
    widths = [
        max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(headers)
    ]
    print("  ".join(h.ljust(w) for h, w in zip(headers, widths, strict=True)).rstrip())
    for r in rows:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip())


def init_cmd(
    directory: Path = typer.Argument(
        ..., help="Folder to create the project in (may exist, empty)."
    ),
    example: bool = typer.Option(
        False, "--example", help="Scaffold the self-contained example (a simulated unit) instead."
    ),
    protocol: list[str] = typer.Option(
        None,
        "--protocol",
        "-p",
        metavar="NAME",
        help="Write the stages that calibrate this protocol (repeat for several), for data "
        "still to come.",
    ),
) -> None:
    """Create a new project (pipeline.yaml, datasets/, stages/, reports/).

    The pipeline fits the data: its stages calibrate the sessions already in DIRECTORY/datasets/
    (import or simulate them first) and those of each --protocol, and its certificate certifies
    what they compute. With neither, it holds every fit of the reference paper's procedure.

    Examples:
    $ strapcal import rec.csv --format csv --unit imu-1 --session fer-01 --protocol ferraris -C proj
    $ strapcal init proj && strapcal run -C proj
    $ strapcal init --protocol handheld myproject
    $ strapcal init --example demo && strapcal run -C demo
    """
    try:
        dest = _api().init_project(path=directory, example=example, protocols=tuple(protocol or ()))
    except _errors() as exc:
        fail(str(exc))
    except OSError as exc:
        fail(f"cannot create the project: {os_error(exc, fallback=directory)}", code=1)
    print(f"created project in {dest}", file=sys.stderr)


def run_cmd(
    targets: list[str] = typer.Argument(
        None, help="STAGE or STAGE@UNIT, with their upstream (default: everything)."
    ),
    jobs: int = typer.Option(None, "-j", "--jobs", help="Parallel workers (default: CPU count)."),
    executor: str = typer.Option(
        "processes", "--executor", help="Where stages run: inline, processes or dask."
    ),
    address: str = typer.Option(
        None, "--address", help="Dask scheduler address (with --executor dask)."
    ),
    force: bool = typer.Option(False, "--force", help="Recompute the targets even if cached."),
    dry_run: bool = typer.Option(
        False, "--dry-run", help="List what would run and why; run nothing."
    ),
    keep_going: bool = typer.Option(
        False, "--keep-going", "-k", help="Run what does not depend on a failed stage."
    ),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar or summary."),
    verify: bool = typer.Option(
        False,
        "--verify",
        help="Rehash every cached object and published copy first; recompute what is corrupt.",
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the run report as JSON on stdout."),
    project: Path = _PROJECT,
) -> None:
    """Run the pipeline (or TARGETS with their upstream), reusing cached results.

    Progress goes to stderr. Ctrl-C stops the run: finished stages stay cached and
    pipeline.lock is left as it was; the next run completes the rest.

    A run that fails leaves reports/ and pipeline.lock as they were (what it finished stays
    cached); with --keep-going it publishes and records what succeeded.

    Exits 1 when a stage failed, or when a unit's certificate has no coefficients of its
    certified method (one line per unit says why); with --keep-going every certificate is
    still written.

    A cached file is trusted while its size, mtime, inode and ctime are unchanged (any write
    changes its ctime); --verify rehashes everything (see also 'strapcal verify').

    Examples:
    $ strapcal run
    $ strapcal run acc_triad@sim-0001 --force
    $ strapcal run --dry-run
    """
    check_lock(project)
    pipe = None if dry_run else _check_writable(project)
    try:
        report = _api().run(
            project=pipe if pipe is not None else project,
            targets=tuple(targets or ()),
            jobs=jobs,
            executor=executor,
            address=address,
            force=force,
            dry_run=dry_run,
            keep_going=keep_going,
            quiet=quiet,
            verify=verify,
        )
    except _errors() as exc:
        fail(str(exc))
    if as_json:
        _emit_json(report.to_json())
    if dry_run:
        if not as_json:
            if report.interrupted:
                print(f"note: {report.interrupted}", file=sys.stderr)
            for iid, reason in sorted(report.would_run.items()):
                print(f"would run {iid}: {reason}")
            for iid, reason in sorted(report.would_publish.items()):
                print(f"would publish {iid}: {reason}")
            publish = f", {len(report.would_publish)} to publish" if report.would_publish else ""
            print(
                f"{len(report.would_run)} to run{publish}, "
                f"{len(report.cached) - len(report.would_publish)} up to date",
                file=sys.stderr,
            )
        return
    # one line per distinct error (the files it names aside): a full disk fails every
    # instance writing at that moment; the line shows the first one's file
    by_error: dict[str, tuple[str, list[str]]] = {}
    for iid, err in sorted(report.failed.items()):
        line = one_line(err)
        by_error.setdefault(re.sub(r"'[^']*'", "''", line), (line, []))[1].append(iid)
    for line, iids in by_error.values():
        more = f" and {len(iids) - 3} more" if len(iids) > 3 else ""
        print(f"failed {', '.join(iids[:3])}{more}: {line}", file=sys.stderr)
    if report.held_back:
        n = len(report.held_back)
        print(
            f"nothing published: reports/ and pipeline.lock are as they were; {n} finished "
            f"result{'s are' if n != 1 else ' is'} cached for the next run (--keep-going "
            "publishes what succeeds)",
            file=sys.stderr,
        )
    for unit, why in sorted(report.incomplete.items()):
        print(f"not calibrated {unit}: {why}", file=sys.stderr)
    if not quiet:
        tail = (
            f", {len(report.incomplete)} units without certified coefficients"
            if report.incomplete
            else ""
        )
        print(
            f"{len(report.executed)} ran, {len(report.cached)} cached, {len(report.failed)} failed, "
            f"{len(report.skipped)} skipped{tail} ({report.wall_seconds:.2f} s)",
            file=sys.stderr,
        )
    if report.failed or report.incomplete:
        raise typer.Exit(1)


def status_cmd(
    why: bool = typer.Option(False, "--why", help="Say what changed for stale instances."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON on stdout."),
    targets: list[str] = typer.Argument(
        None, help="STAGE or STAGE@UNIT, with their upstream (default: everything)."
    ),
    project: Path = _PROJECT,
) -> None:
    """Show each stage instance as up to date, stale or unpublished (--why: what changed).

    A stale instance's reasons name the param, code, input or library version that changed; a
    run recomputes it. An unpublished one is cached, but pipeline.lock or its published copy in
    reports/ is not that result (a run that was killed, for one): a run only writes them. A
    note on stderr says when the last run was interrupted.
    """
    check_lock(project)
    try:
        rows = _api().status(project=project, targets=tuple(targets or ()))
        note = _api().interrupted(project=project)
    except _errors() as exc:
        fail(str(exc))
    if note:
        print(f"note: {note}", file=sys.stderr)
    if as_json:
        _emit_json([r.to_json() for r in rows])
        return
    for r in rows:
        line = f"{r.instance}: {r.state}"
        if why and r.reasons:
            line += " (" + "; ".join(r.reasons) + ")"
        print(line)


def verify_cmd(
    report_file: Path = typer.Argument(
        None,
        metavar="[REPORT]",
        help="A signed certificate to check (with --pubkey); without it, the project's cache.",
    ),
    pubkey: Path = typer.Option(
        None, "--pubkey", metavar="FILE", help="PEM Ed25519 public key the REPORT was signed with."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the report as JSON on stdout."),
    project: Path = _PROJECT,
) -> None:
    """Check integrity: the project's cache (no REPORT), or a signed certificate's signature.

    Without REPORT: rehash every object pipeline.lock names, and every published copy; change
    nothing. A run trusts a cached file while its size, mtime, inode and ctime are unchanged,
    which a change below the file system (a failing disk) keeps; verify reads every byte. Each
    problem is one line naming the file and the instance; exits 1 when there is one. 'strapcal
    run --verify' then recomputes what is corrupt and rewrites what differs.

    With REPORT (a certificate signed by 'strapcal sign') and --pubkey: check the Ed25519
    signature and name each section changed since signing; exits 1 when the signature does not
    hold or anything changed.

    Examples:
    $ strapcal verify
    $ strapcal verify || strapcal run --verify
    $ strapcal verify reports/imu-7.signed.html --pubkey ~/keys/lab.pub.pem
    """
    if report_file is not None:
        _verify_signature(report_file, pubkey, as_json=as_json)
        return
    if pubkey is not None:
        fail("--pubkey checks a signed certificate: give the REPORT to check")
    check_lock(project)
    try:
        report = _api().verify(project=project)
    except _errors() as exc:
        fail(str(exc))
    if as_json:
        _emit_json(report.to_json())
    else:
        for line in report.problems:
            print(f"bad {line}", file=sys.stderr)
        print(
            f"verified {report.objects} objects ({report.bytes / 1e6:.1f} MB) and "
            f"{report.published} published copies: "
            + (f"{len(report.problems)} problems" if report.problems else "all intact"),
            file=sys.stderr,
        )
    if report.problems:
        if not as_json:
            print("run 'strapcal run --verify' to recompute and republish them", file=sys.stderr)
        raise typer.Exit(1)


def _verify_signature(report_file: Path, pubkey: Path | None, *, as_json: bool) -> None:
    from strapcal.report.signing import verify_certificate

    if pubkey is None:
        fail(f"{report_file}: give --pubkey FILE, the public key it was signed with")
    try:
        text = report_file.read_text(encoding="utf-8")
        pem = pubkey.read_bytes()
        problems = verify_certificate(text, pem, key_source=str(pubkey))
    except _errors() as exc:
        fail(f"{report_file}: {exc}")
    except (OSError, UnicodeDecodeError) as exc:
        fail(f"{report_file}: cannot read it ({exc})")
    if as_json:
        _emit_json({"ok": not problems, "report": str(report_file), "problems": problems})
    for line in problems if not as_json else []:
        print(f"bad {report_file}: {line}", file=sys.stderr)
    if problems:
        raise typer.Exit(1)
    if not as_json:
        print(f"{report_file}: signature holds; nothing changed since signing", file=sys.stderr)


def dag_cmd(
    mermaid: bool = typer.Option(False, "--mermaid", help="Print a Mermaid flowchart instead."),
    project: Path = _PROJECT,
) -> None:
    """Print the stage graph (stages, their inputs and outputs)."""
    try:
        sys.stdout.write(_api().dag(project=project, mermaid=mermaid))
    except _errors() as exc:
        fail(str(exc))


def _stage_doc(spec: Any) -> dict[str, Any]:
    import dataclasses

    params = []
    for f in dataclasses.fields(spec.params):
        if f.default is not dataclasses.MISSING:
            default: Any = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            default = None
        params.append({"name": f.name, "type": str(f.type), "default": default})
    return {
        "name": spec.name,
        "scope": "foreach: units" if spec.scope == "unit" else "collect: units",
        "description": spec.description,
        "inputs": list(spec.inputs),
        "optional_inputs": list(spec.optional_inputs),
        "outputs": list(spec.outputs),
        "reads_datasets": spec.sources,
        "params": params,
    }


def stages_cmd(
    name: str = typer.Argument(None, help="One stage (e.g. fit.acc_triad): its params in full."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON on stdout."),
) -> None:
    """List the registered stages (what `uses:` accepts): inputs, outputs, params.

    Examples: `strapcal stages`, `strapcal stages fit.acc_triad`, `strapcal stages --json`.
    """
    import json

    from strapcal.pipeline.registry import all_stages, get_stage

    try:
        specs = [get_stage(name)] if name else list(all_stages().values())
    except _errors() + (KeyError,) as exc:
        fail(str(exc).strip("'\""))
    docs = [_stage_doc(s) for s in specs]
    if as_json:
        json.dump(docs if name is None else docs[0], sys.stdout, indent=2, default=repr)
        sys.stdout.write("\n")
        return
    for d in docs:
        print(f"{d['name']}  [{d['scope']}]  {d['description']}")
        req = ", ".join(d["inputs"]) or "-"
        opt = ", ".join(d["optional_inputs"])
        print(f"  inputs: {req}" + (f"; optional: {opt}" if opt else ""))
        print(
            f"  outputs: {', '.join(d['outputs'])}"
            + ("; reads datasets/<unit>/" if d["reads_datasets"] else "")
        )
        if name is not None:
            for p in d["params"]:
                print(f"  param {p['name']}: {p['type']} = {p['default']!r}")
        else:
            print(f"  params: {', '.join(p['name'] for p in d['params']) or '-'}")


def show_cmd(
    instance: str = typer.Argument(..., help="STAGE@UNIT (or STAGE for a collect stage)."),
    output: str = typer.Argument(None, help="Output name (default: the first)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON on stdout."),
    project: Path = _PROJECT,
) -> None:
    """Show an instance's cached output: schema, first rows and object path.

    Examples:
    $ strapcal show segment@sim-0001
    $ strapcal show acc_triad@sim-0001 coefficients --json
    """
    check_lock(project)
    try:
        res = _api().show(project=project, instance=instance, output=output)
    except _errors() as exc:
        fail(str(exc))
    if as_json:
        _emit_json(res.to_json())
        return
    print(f"{res.instance} {res.output}: {res.kind}, {res.path}")
    for col, dtype in res.schema.items():
        print(f"  {col}: {dtype}")
    print(res.head)


def gc_cmd(
    dry_run: bool = typer.Option(False, "--dry-run", help="Only list what would be removed."),
    project: Path = _PROJECT,
) -> None:
    """Remove cached objects that no lock entry or run record refers to."""
    check_lock(project)
    try:
        res = _api().gc(project=project, dry_run=dry_run)
    except _errors() as exc:
        fail(str(exc))
    verb = "would remove" if dry_run else "removed"
    for rel in res.removed:
        print(f"{verb} {rel}")
    print(
        f"{verb} {len(res.removed)} objects, {res.bytes_freed} bytes freed; kept {res.kept}",
        file=sys.stderr,
    )


def _diff_cmd(kind: str, rev: str, as_json: bool, project: Path | None) -> None:
    api = _api()
    try:
        fn = api.params_diff if kind == "params" else api.metrics_diff
        rows = fn(project=project, rev=rev)
    except _errors() as exc:
        fail(str(exc))
    if as_json:
        _emit_json([r.to_json() for r in rows])
        return
    if not rows:
        print(f"no {kind} changed since {rev}", file=sys.stderr)
        return
    _table(
        ["instance", kind[:-1] if kind == "params" else "metric", rev, "workspace"],
        [[r.instance, r.name, repr(r.old), repr(r.new)] for r in rows],
    )


params_app = typer.Typer(
    help="Compare params across git revisions of pipeline.lock.", no_args_is_help=True
)
metrics_app = typer.Typer(
    help="Compare metrics across git revisions of pipeline.lock.", no_args_is_help=True
)


@params_app.command("diff")
def params_diff_cmd(
    rev: str = typer.Argument("HEAD", help="Git revision to compare with."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON on stdout."),
    project: Path = _PROJECT,
) -> None:
    """List the params that changed between pipeline.lock at REV and the working copy."""
    _diff_cmd("params", rev, as_json, project)


@metrics_app.command("diff")
def metrics_diff_cmd(
    rev: str = typer.Argument("HEAD", help="Git revision to compare with."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON on stdout."),
    project: Path = _PROJECT,
) -> None:
    """List the metrics that changed between pipeline.lock at REV and the working copy."""
    _diff_cmd("metrics", rev, as_json, project)


def register(app: typer.Typer) -> None:
    """Add the engine commands to ``app`` (and the one-line usage errors of the whole CLI)."""
    install(app)
    for name, fn in (
        ("init", init_cmd),
        ("run", run_cmd),
        ("status", status_cmd),
        ("dag", dag_cmd),
        ("show", show_cmd),
        ("stages", stages_cmd),
        ("gc", gc_cmd),
        ("verify", verify_cmd),
    ):
        app.command(name, help=help_text(fn.__doc__))(fn)
    app.add_typer(params_app, name="params")
    app.add_typer(metrics_app, name="metrics")
