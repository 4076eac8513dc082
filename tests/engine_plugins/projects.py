"""Temporary toy projects for the engine tests (run through the real CLI and API)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

__all__ = [
    "PLUGIN_DIR",
    "cli",
    "make_project",
    "run_json",
    "session_processes",
    "snapshot",
    "write_pipeline",
]

PLUGIN_DIR = Path(__file__).resolve().parent

BASE_PIPELINE = """\
schema: 1
project: toy
units: {{glob: "u*"}}
params:
  factor: 3
plugins: [toy_source.py, toy.py{extra_plugins}]
stages:
  src:
    uses: toy.source
  scaled:
    uses: toy.scale
    deps: {{readings: src.readings}}
    params: {{factor: "${{params.factor}}", note: "{note}", tags: [a, b]}}
  summary:
    uses: toy.summary
    collect: units
    deps: [scaled.readings]
  report:
    uses: toy.report
    deps: {{readings: scaled.readings}}
    params: {{title: "Unit ${{params.factor}}"}}
    outs: {{html: "reports/{{unit}}.html"}}
{extra_stages}"""


def write_pipeline(
    root: Path, *, factor: Any = 3, note: str = "", extra_stages: str = "", extra_plugins: str = ""
) -> None:
    """(Re)write root/pipeline.yaml from the base toy pipeline."""
    text = BASE_PIPELINE.format(note=note, extra_stages=extra_stages, extra_plugins=extra_plugins)
    text = text.replace("factor: 3\n", f"factor: {factor}\n", 1)
    (root / "pipeline.yaml").write_text(text)


def make_project(
    parent: Path, *, name: str = "proj", units: tuple[str, ...] = ("u1", "u2", "u3"), **kwargs: Any
) -> Path:
    """A toy project: datasets/<unit>/s1/{a,b}.bin, the toy plugins, pipeline.yaml."""
    root = parent / name
    for i, unit in enumerate(units):
        d = root / "datasets" / unit / "s1"
        d.mkdir(parents=True)
        (d / "a.bin").write_bytes(f"unit {unit} a {i}".encode())
        (d / "b.bin").write_bytes(bytes(range(i, i + 50)))
    for plugin in ("toy.py", "toy_source.py", "bad.py"):
        shutil.copy(PLUGIN_DIR / plugin, root / plugin)
    write_pipeline(root, **kwargs)
    return root


def cli(
    root: Path | None, *args: str, timeout: float = 180, **popen: Any
) -> subprocess.CompletedProcess[str]:
    """Run the ``strapcal`` CLI in a fresh interpreter (on project ``root`` unless ``None``)."""
    cmd = [sys.executable, "-c", "from strapcal.cli import main; main()", *args]
    if root is not None:
        cmd += ["--project", str(root)]
    env = {**os.environ, "PYTHONHASHSEED": "random"}
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env, **popen)


def run_json(root: Path, *args: str, ok: bool = True) -> dict[str, Any]:
    """``strapcal run --json ARGS`` and its parsed report."""
    proc = cli(root, "run", "--json", "-q", *args)
    if ok and proc.returncode != 0:
        raise AssertionError(f"run failed ({proc.returncode}): {proc.stderr}")
    report: dict[str, Any] = json.loads(proc.stdout)
    report["_returncode"] = proc.returncode
    report["_stderr"] = proc.stderr
    return report


def snapshot(root: Path) -> dict[str, bytes]:
    """Every file of the project except datasets/ and plugin sources: path -> bytes."""
    out = {}
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root).as_posix()
        if p.is_file() and not rel.startswith("datasets/"):
            out[rel] = p.read_bytes()
    return out


def session_processes(sid: int) -> list[Any]:
    """The live (not zombie) processes of session ``sid`` (psutil.Process objects).

    A driver started with ``start_new_session=True`` has its pid as session id, and every process
    it starts keeps that id even once re-parented to PID 1.
    """
    import psutil

    out = []
    for p in psutil.process_iter():
        try:
            if os.getsid(p.pid) == sid and p.status() != psutil.STATUS_ZOMBIE:
                out.append(p)
        except (ProcessLookupError, PermissionError, psutil.NoSuchProcess):
            continue
    return out
