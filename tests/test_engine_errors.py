"""Bad pipeline.yaml input: one located line, non-zero exit, nothing on disk changed."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

import strapcal.api as api
from engine_plugins.projects import cli, make_project, snapshot
from strapcal.errors import ConfigError

HEAD = "schema: 1\nproject: toy\nunits: [u1, u2]\nplugins: [toy_source.py, toy.py]\n"
SRC = "stages:\n  src:\n    uses: toy.source\n"

CASES = {
    "malformed_yaml": (
        HEAD + SRC + "  scaled: {uses: toy.scale\n",
        r"pipeline.yaml:\d+:\d+: invalid YAML",
    ),
    "python_tag": (
        HEAD + SRC + "    params: !!python/object:os.system {}\n",
        r"pipeline.yaml:8:13: tag '!!python/object:os.system' is not allowed",
    ),
    "unknown_top_key": (
        HEAD + SRC + "stagse: {}\n",
        r"pipeline.yaml:8:1: unknown key 'stagse' in pipeline.yaml; did you mean 'stages'",
    ),
    "unknown_stage_key": (
        HEAD + SRC + "    dpes: {}\n",
        r"pipeline.yaml:8:5: unknown key 'dpes' in stages.src; did you mean 'deps'",
    ),
    "unknown_stage": (
        HEAD + "stages:\n  src:\n    uses: toy.sourse\n",
        r"pipeline.yaml:7:11: stages.src.uses: unknown stage 'toy.sourse'; did you mean 'toy.source'",
    ),
    "dep_missing_output": (
        HEAD + SRC + "  scaled:\n    uses: toy.scale\n    deps: {readings: src.reading}\n",
        r"pipeline.yaml:10:12: stages.scaled.deps.readings: stage 'src' \(toy.source\) has no output 'reading'; did you mean 'readings'",
    ),
    "dep_missing_stage": (
        HEAD + SRC + "  scaled:\n    uses: toy.scale\n    deps: {readings: sr.readings}\n",
        r"pipeline.yaml:10:12: stages.scaled.deps.readings: no stage 'sr'; did you mean 'src'",
    ),
    "missing_required_input": (
        HEAD + SRC + "  scaled:\n    uses: toy.scale\n",
        r"pipeline.yaml:8:3: stages.scaled: required input\(s\) 'readings' of 'toy.scale' not bound",
    ),
    "cycle": (
        HEAD
        + "stages:\n  a:\n    uses: toy.scale\n    deps: {readings: b.readings}\n"
        + "  b:\n    uses: toy.scale\n    deps: {readings: a.readings}\n",
        r"pipeline.yaml:\d+:\d+: dependency cycle: a -> b -> a",
    ),
    "undefined_param": (
        HEAD + "params: {factor: 2}\n" + SRC + "  scaled:\n    uses: toy.scale\n"
        "    deps: {readings: src.readings}\n    params: {factor: '${params.facter}'}\n",
        r"pipeline.yaml:12:22: undefined \$\{params.facter\} in stages.scaled.params.factor; did you mean 'factor'",
    ),
    "unit_with_slash": (
        HEAD.replace("[u1, u2]", "[u1, ../u2]") + SRC,
        r"pipeline.yaml:3:13: units\[1\]: invalid unit id '../u2'",
    ),
    "unit_dotdot": (
        HEAD.replace("[u1, u2]", "[u1, '..']") + SRC,
        r"pipeline.yaml:3:13: units\[1\]: invalid unit id '..'",
    ),
    "glob_without_datasets": (
        HEAD.replace("[u1, u2]", "{glob: '*'}") + SRC,
        r"pipeline.yaml:3:15: units: \{glob: '\*'\} needs a datasets/ folder",
    ),
    "param_unknown_field": (
        HEAD
        + SRC
        + "  scaled:\n    uses: toy.scale\n    deps: {readings: src.readings}\n    params: {factr: 2}\n",
        r"pipeline.yaml:11:14: unknown param 'factr' in stages.scaled.params; did you mean 'factor'",
    ),
    "param_wrong_type": (
        HEAD
        + SRC
        + "  scaled:\n    uses: toy.scale\n    deps: {readings: src.readings}\n    params: {factor: fast}\n",
        r"pipeline.yaml:11:22: stages.scaled.params.factor = 'fast' is not a number",
    ),
    "param_literal_choice": (
        HEAD
        + SRC
        + "  scaled:\n    uses: toy.scale\n    deps: {readings: src.readings}\n    params: {mode: mull}\n",
        r"pipeline.yaml:11:20: stages.scaled.params.mode = 'mull' is not one of 'mul', 'add'; did you mean 'mul'",
    ),
    "param_post_init": (
        HEAD
        + SRC
        + "  scaled:\n    uses: toy.scale\n    deps: {readings: src.readings}\n    params: {factor: -1}\n",
        r"pipeline.yaml:11:13: stages.scaled.params: factor must be >= 0, got -1.0",
    ),
    "wrong_fanout": (
        HEAD
        + SRC
        + "  summary:\n    uses: toy.summary\n    foreach: units\n    deps: [src.readings]\n",
        r"pipeline.yaml:10:5: stages.summary: stage 'toy.summary' is a fleet stage; use 'collect: units'",
    ),
}


def _project(tmp_path: Path, text: str) -> Path:
    root = make_project(tmp_path)
    if "glob: '*'" in text:
        import shutil

        shutil.rmtree(root / "datasets")
    (root / "pipeline.yaml").write_text(text)
    return root


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_pipeline_is_one_located_line_and_changes_nothing(tmp_path: Path, case: str) -> None:
    text, pattern = CASES[case]
    root = _project(tmp_path, text)
    before = snapshot(root)
    with pytest.raises(ConfigError) as info:
        api.run(project=root, executor="inline", quiet=True)
    msg = str(info.value)
    assert "\n" not in msg
    assert re.match(pattern, msg), msg
    assert snapshot(root) == before
    assert not (root / ".strapcal").exists() and not (root / "stages").exists()


@pytest.mark.parametrize(
    ("case", "verb"),
    [
        ("python_tag", ("run",)),
        ("cycle", ("status", "--why")),
        ("unknown_stage", ("run", "--dry-run")),
    ],
)
def test_cli_prints_one_line_and_exits_nonzero(
    tmp_path: Path, case: str, verb: tuple[str, ...]
) -> None:
    text, pattern = CASES[case]
    root = _project(tmp_path, text)
    before = snapshot(root)
    proc = cli(root, *verb)
    assert proc.returncode != 0
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and re.match("error: " + pattern, lines[0]), proc.stderr
    assert snapshot(root) == before


def test_valid_params_are_coerced(tmp_path: Path) -> None:
    text = (
        HEAD
        + SRC
        + (
            "  scaled:\n    uses: toy.scale\n    deps: {readings: src.readings}\n"
            "    params: {factor: 2, tags: [x, y], offset: 1}\n"
        )
    )
    root = _project(tmp_path, text)
    pipe = api.load_project(project=root)
    params = pipe.stages["scaled"].params
    assert params.factor == 2.0 and isinstance(params.factor, float)
    assert params.tags == ("x", "y") and params.offset == 1.0 and params.mode == "mul"


def test_stale_lock_of_a_killed_process_does_not_block(tmp_path: Path) -> None:
    root = make_project(tmp_path)
    (root / ".strapcal").mkdir()
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import fcntl, os, time\n"
            f"fd = os.open({str(root / '.strapcal' / 'lock')!r}, os.O_RDWR | os.O_CREAT)\n"
            "fcntl.flock(fd, fcntl.LOCK_EX)\n"
            "os.write(fd, str(os.getpid()).encode())\n"
            "print('locked', flush=True)\n"
            "time.sleep(600)\n",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert holder.stdout is not None and holder.stdout.readline().strip() == "locked"
    os.kill(holder.pid, 9)
    holder.wait()
    assert (root / ".strapcal" / "lock").read_text() == str(holder.pid)  # left behind
    t0 = time.monotonic()
    proc = cli(root, "run", "-q", "--executor", "inline")
    assert proc.returncode == 0, proc.stderr
    assert "waiting for another strapcal run" not in proc.stderr
    assert time.monotonic() - t0 < 120
    assert (root / "pipeline.lock").is_file()
