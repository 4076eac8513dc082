"""Bounded input, through the CLI as a user meets it: alias bombs in every YAML file a user
writes, error lines capped with their location kept, and simulator parameters within physical
ranges. Each refusal is one ``error:`` line, comes fast, and leaves nothing behind."""

from __future__ import annotations

import re
import time
from pathlib import Path

import pytest
import yaml

from engine_plugins.projects import cli, make_project, run_json, snapshot
from strapcal.cli._common import MAX_MESSAGE_CHARS
from strapcal.errors import ConfigError
from strapcal.pipeline.yamlio import load_yaml
from strapcal.yamlsafe import MAX_ALIAS_NODES, check_aliases, safe_load

#: Nine levels of nine aliases: 9**9 = 387 million leaves once expanded.
BOMB_LINES = ['l0: &l0 ["x","x","x","x","x","x","x","x","x"]'] + [
    f"l{i}: &l{i} [" + ",".join([f"*l{i - 1}"] * 9) + "]" for i in range(1, 9)
]
BOMB = "\n".join(BOMB_LINES) + "\n"
#: What a refused bomb's error says, after its ``file:LINE:COL:`` location.
BOMB_ERROR = r":\d+:\d+: aliases expand this file to \d+ nodes, \d+ more than written"
#: Generous bound for a refusal, interpreter start-up included (the bomb took 30-55 s before).
FAST_S = 15.0


def _one_error_line(proc: object, pattern: str) -> str:
    stderr = proc.stderr  # type: ignore[attr-defined]
    assert proc.returncode != 0, stderr  # type: ignore[attr-defined]
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr[:2000]
    assert re.match("error: " + pattern, lines[0]), lines[0]
    return str(lines[0])


def _timed_cli(root: Path | None, *args: str) -> tuple[object, float]:
    t0 = time.perf_counter()
    proc = cli(root, *args, timeout=120)
    return proc, time.perf_counter() - t0


# ------------------------------------------------------------------------------ alias bombs
@pytest.mark.parametrize("verb", [("run",), ("status",)])
def test_alias_bomb_under_params_is_one_fast_line(tmp_path: Path, verb: tuple[str, ...]) -> None:
    root = make_project(tmp_path)
    text = (root / "pipeline.yaml").read_text()
    indented = "".join(f"  {line}\n" for line in BOMB_LINES)
    (root / "pipeline.yaml").write_text(text.replace("params:\n", "params:\n" + indented, 1))
    before = snapshot(root)
    proc, seconds = _timed_cli(root, *verb)
    line = _one_error_line(proc, "pipeline.yaml" + BOMB_ERROR)
    # located at the anchor repeated the most (l7, on the params' eighth line)
    first = text.splitlines().index("params:") + 1
    assert line.startswith(f"error: pipeline.yaml:{first + 8}:"), line
    assert seconds < FAST_S
    assert snapshot(root) == before


def test_recursive_alias_in_pipeline_yaml_is_refused(tmp_path: Path) -> None:
    root = make_project(tmp_path)
    text = (root / "pipeline.yaml").read_text()
    (root / "pipeline.yaml").write_text(text.replace("params:\n", "params:\n  me: &me [*me]\n", 1))
    proc = cli(root, "status")
    _one_error_line(proc, r"pipeline.yaml:\d+:\d+: this anchor is used inside itself")


def test_small_anchors_still_work(tmp_path: Path) -> None:
    """Aliases are not refused as such: a param given through an alias and a merge key loads
    to the same params as written out, so the run that follows finds everything cached."""
    root = make_project(tmp_path)
    first = run_json(root)
    assert first["executed"] and not first["failed"]
    text = (root / "pipeline.yaml").read_text()
    aliased = text.replace("  factor: 3\n", "  factor: &f 3\n", 1).replace(
        'params: {factor: "${params.factor}", note:', "params: {<<: {factor: *f}, note:", 1
    )
    assert aliased.count("*f") == 1 and aliased.count("&f") == 1
    (root / "pipeline.yaml").write_text(aliased)
    again = run_json(root)
    assert again["executed"] == [] and again["cached"] == first["executed"]


@pytest.fixture(scope="module")
def sim_project(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A project with one small simulated session (eighteen_position at 20 Hz)."""
    root = tmp_path_factory.mktemp("sim") / "proj"
    assert cli(None, "init", str(root)).returncode == 0
    proc = cli(
        None, "simulate", str(root / "datasets"), "-p", "eighteen_position", "--sample-rate", "20"
    )
    assert proc.returncode == 0, proc.stderr
    return root


def test_alias_bomb_in_session_yaml_names_the_file(sim_project: Path, tmp_path: Path) -> None:
    import shutil

    root = tmp_path / "proj"
    shutil.copytree(sim_project, root)
    session_yaml = root / "datasets" / "sim-0001" / "eighteen_position" / "session.yaml"
    n_lines = len(session_yaml.read_text().splitlines())
    session_yaml.write_text(session_yaml.read_text() + BOMB)
    proc, seconds = _timed_cli(root, "units")
    rel = re.escape("datasets/sim-0001/eighteen_position/session.yaml")
    line = _one_error_line(proc, r"\S*" + rel + BOMB_ERROR)
    assert f"session.yaml:{n_lines + 8}:" in line  # the l7 anchor
    assert seconds < FAST_S


def test_alias_bomb_in_a_protocol_file(tmp_path: Path) -> None:
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text(BOMB)
    for args in (
        ("protocols", "show", str(bomb)),
        ("simulate", str(tmp_path / "ds"), "-p", str(bomb)),
    ):
        proc, seconds = _timed_cli(None, *args)
        _one_error_line(proc, re.escape(str(bomb)) + BOMB_ERROR)
        assert seconds < FAST_S
    assert not (tmp_path / "ds").exists()


def test_alias_bomb_in_a_sensor_model_file(sim_project: Path, tmp_path: Path) -> None:
    bomb = tmp_path / "model.yaml"
    bomb.write_text(BOMB)
    samples = sim_project / "datasets" / "sim-0001" / "eighteen_position" / "samples.parquet"
    args = ("calibrate", str(samples), "--protocol", "eighteen_position")
    proc, seconds = _timed_cli(None, *args, "--sensor-model", str(bomb))
    _one_error_line(proc, re.escape(str(bomb)) + BOMB_ERROR)
    assert seconds < FAST_S


def test_alias_limit_is_exact() -> None:
    """``a`` is a 4-node list (itself and 3 items); each of n aliases to it adds 4 nodes."""
    n = 25
    text = "a: &a [1, 2, 3]\nb: [" + ", ".join(["*a"] * n) + "]\n"
    node = yaml.compose(text)
    check_aliases(node, source="f.yaml", limit=4 * n)
    with pytest.raises(ConfigError, match=rf"^f.yaml:1:4: .* to {8 + 4 * n} nodes, {4 * n} more"):
        check_aliases(node, source="f.yaml", limit=4 * n - 1)
    assert MAX_ALIAS_NODES >= 10_000  # real files with a few anchors are far below it


def test_every_loader_applies_the_limit() -> None:
    """The pure-Python and libyaml loaders and the located pipeline loader all refuse a bomb,
    and give the same data as ``yaml.safe_load`` for a file within the limit."""
    small = "x: &m {k: 1}\ny:\n  <<: *m\n  j: [*m, *m]\n"
    loaders = [yaml.SafeLoader, getattr(yaml, "CSafeLoader", yaml.SafeLoader)]
    for loader in loaders:
        assert safe_load(small, source="s.yaml", loader=loader) == yaml.safe_load(small)
        with pytest.raises(ConfigError, match="s.yaml" + BOMB_ERROR):
            safe_load(BOMB, source="s.yaml", loader=loader)
    assert load_yaml(small, filename="p.yaml") == yaml.safe_load(small)
    with pytest.raises(ConfigError, match="p.yaml" + BOMB_ERROR):
        load_yaml(BOMB, filename="p.yaml")


# ------------------------------------------------------------------------- capped messages
def test_huge_error_is_capped_with_its_location(tmp_path: Path) -> None:
    """A 50,000-item list where a string belongs: the error line keeps file:line:col and the
    hint at its end, and stays within the cap (it was ~150 KB)."""
    root = make_project(tmp_path)
    text = (root / "pipeline.yaml").read_text()
    big = "[" + ",".join(["1"] * 50_000) + "]"
    text = text.replace('note: ""', f"note: {big}")
    assert big in text
    (root / "pipeline.yaml").write_text(text)
    line_no = next(i for i, ln in enumerate(text.splitlines(), 1) if big in ln)
    proc = cli(root, "status")
    line = _one_error_line(proc, rf"pipeline.yaml:{line_no}:\d+: stages.scaled.params.note")
    assert len(line) <= len("error: ") + MAX_MESSAGE_CHARS
    assert "[...]" in line and line.endswith("(quote it)")


@pytest.mark.parametrize(
    ("digits", "pattern"),
    [
        (2000, r"--units must be in \[1, 100000\], got 9+ \[\.\.\.\] 9+$"),
        # past Python's 4300-digit int limit it is a usage error; the --help hint is kept
        (
            5000,
            r"strapcal simulate: Invalid value for '--units'.* \[\.\.\.\] 9+'\) "
            r"\(see 'strapcal simulate --help'\)$",
        ),
    ],
)
def test_huge_cli_value_is_capped(tmp_path: Path, digits: int, pattern: str) -> None:
    proc, seconds = _timed_cli(None, "simulate", str(tmp_path / "ds"), "--units", "9" * digits)
    line = _one_error_line(proc, pattern)
    assert len(line) <= len("error: ") + MAX_MESSAGE_CHARS
    assert seconds < FAST_S


# ----------------------------------------------------------------- physical parameter ranges
@pytest.mark.parametrize(
    ("args", "pattern"),
    [
        (("--sample-rate", "1e9"), r"--sample-rate must be a number of Hz in \(0, 100000\]"),
        (("--sample-rate", "nan"), r"--sample-rate must be a number of Hz"),
        (("--units", "200000"), r"--units must be in \[1, 100000\], got 200000"),
        (("--sessions", "5000"), r"--sessions must be in \[1, 1000\], got 5000"),
        (("--mount-error", "90"), r"--mount-error must be a number of degrees in \[0, 45\]"),
        (("--temperatures", "25,1e6"), r"--temperatures must be a temperature in \[-100, 200\]"),
        # 3150 s at 2 kHz is 6.3 million samples, over the 5 million a session may hold
        (
            ("-p", "thermal_plateaus", "--sample-rate", "2000"),
            r"protocol 'thermal_plateaus' lasts \d+ s: at 2000 Hz that is \d+ samples, more than "
            r"the 5000000 .*lower the sample rate to at most \d+ Hz",
        ),
    ],
)
def test_simulate_refuses_out_of_range_params(
    tmp_path: Path, args: tuple[str, ...], pattern: str
) -> None:
    out = tmp_path / "ds"
    proc, seconds = _timed_cli(None, "simulate", str(out), *args)
    _one_error_line(proc, pattern)
    assert seconds < FAST_S
    assert not any(out.rglob("*.parquet")) if out.exists() else True


def test_pipeline_sample_rate_out_of_range_fails_fast(sim_project: Path, tmp_path: Path) -> None:
    """``sample_rate_hz: 1.0e+9`` in the example's simulate stage gave a MemoryError (1.11 TiB)."""
    root = tmp_path / "demo"
    assert cli(None, "init", "--example", str(root)).returncode == 0
    text = (root / "pipeline.yaml").read_text()
    new = text.replace(
        "      seed: ${params.seed}\n",
        "      seed: ${params.seed}\n      sample_rate_hz: 1.0e+9\n",
        1,
    )
    assert new != text
    (root / "pipeline.yaml").write_text(new)
    proc, seconds = _timed_cli(root, "run", "-q")
    assert proc.returncode != 0
    assert "MemoryError" not in proc.stderr and "Traceback" not in proc.stderr
    # refused when the pipeline is loaded, located, before anything runs (or is written)
    assert re.search(
        r"^error: pipeline\.yaml:\d+:\d+: .*sample_rate_hz must be a number of Hz in "
        r"\(0, 100000\], got 1000000000\.0",
        proc.stderr,
        re.M,
    ), proc.stderr
    assert not (root / "pipeline.lock").exists()
    assert seconds < FAST_S


@pytest.mark.parametrize(
    ("steps", "pattern"),
    [
        (
            "- {kind: static, duration_s: 1.0e+9, gravity: +z}",
            r"steps\[0\]: duration_s 1000000000\.0 is outside 0 to 604800 s",
        ),
        (
            "- {kind: static, duration_s: 2, gravity: +z, temperature_c: 1.0e+4}",
            r"steps\[0\]: temperature_c 10000\.0 is outside -100 to 200 C",
        ),
        (
            "- {kind: rate, duration_s: 2, rate_axis: +z, rate_dps: 1.0e+6}",
            r"steps\[0\]: rate_dps 1000000\.0 is outside -20000 to 20000 deg/s",
        ),
        (  # a billion tilt steps: refused before one is built
            "- sweep: {kind: static, axis: x, tilt_about: y, from_deg: -90, to_deg: 90, "
            "step_deg: 1.8e-7, duration_s: 1}",
            r"steps\[0\]: sweep from -90 to 90 by 1\.8e-07 has more than 10000 steps",
        ),
        (
            "- repeat: {times: 100000000, steps: [{kind: static, duration_s: 1, gravity: +z}]}",
            r"steps\[0\]: times 100000000 is more than 10000 repetitions",
        ),
        (  # nested repeats within each limit, too many together
            "- repeat: {times: 200, steps: [{repeat: {times: 200, steps: "
            "[{kind: static, duration_s: 1, gravity: +z}]}}]}",
            r"steps\[0\]: the repeat makes 40000 steps, more than 10000",
        ),
    ],
)
def test_protocol_numbers_have_physical_ranges(tmp_path: Path, steps: str, pattern: str) -> None:
    path = tmp_path / "odd.yaml"
    path.write_text(f"name: odd\nversion: 1\nsteps:\n{steps}\n")
    proc, seconds = _timed_cli(None, "protocols", "show", str(path))
    _one_error_line(proc, re.escape(str(path)) + r".*" + pattern)
    assert seconds < FAST_S
