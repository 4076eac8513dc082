"""Bad input across the command line: one ``error:`` line, a non-zero exit, nothing changed.

Every case runs the real ``strapcal`` in a subprocess inside a copy of the example project and
checks that stderr is exactly one line starting with ``error:`` that names the offending file,
option or value, that no traceback is printed, that the exit code is non-zero (2 for usage and
configuration errors) and that no file of the project changed (paths and bytes).
"""

from __future__ import annotations

import hashlib
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

CLI = [sys.executable, "-c", "from strapcal.cli import main; main()"]


def _cli(args: list[str], *, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*CLI, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout, check=False
    )


def _snapshot(root: Path) -> dict[str, str]:
    """Every file and folder under ``root``: relative path -> sha256 of the bytes ('dir')."""
    out: dict[str, str] = {}
    for path in sorted(root.rglob("*")):
        rel = path.relative_to(root).as_posix()
        out[rel] = "dir" if path.is_dir() else hashlib.sha256(path.read_bytes()).hexdigest()
    return out


@pytest.fixture(scope="module")
def example(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A freshly scaffolded example project (not run)."""
    base = tmp_path_factory.mktemp("example")
    res = _cli(["init", "--example", "proj"], cwd=base)
    assert res.returncode == 0, res.stderr
    return base / "proj"


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Input files outside the project: a good-looking CSV, junk, corrupt Parquet, bad YAML."""
    d = tmp_path_factory.mktemp("files")
    rows = "\n".join(f"{i * 0.01:.2f},0,0,9.8,0,0,0" for i in range(500))
    (d / "flat.csv").write_text("t,acc_x,acc_y,acc_z,gyr_x,gyr_y,gyr_z\n" + rows + "\n")
    (d / "junk.csv").write_text("a,b\n1,2\n")
    (d / "corrupt.parquet").write_bytes(b"\x00\x01not parquet")
    (d / "broken.yaml").write_text("steps: [\n")
    (d / "recording.json").write_text("{}\n")
    return d


Setup = Callable[[Path], None]


def _edit(old: str, new: str) -> Setup:
    def setup(p: Path) -> None:
        path = p / "pipeline.yaml"
        text = path.read_text()
        assert old in text, old
        path.write_text(text.replace(old, new, 1))

    return setup


def _write(rel: str, data: bytes) -> Setup:
    def setup(p: Path) -> None:
        (p / rel).parent.mkdir(parents=True, exist_ok=True)
        (p / rel).write_bytes(data)

    return setup


def _remove(rel: str) -> Setup:
    def setup(p: Path) -> None:
        target = p / rel
        shutil.rmtree(target) if target.is_dir() else target.unlink()

    return setup


def _chain(*steps: Setup) -> Setup:
    def setup(p: Path) -> None:
        for step in steps:
            step(p)

    return setup


def _nothing(p: Path) -> None:
    return None


# (id, setup of the project copy, arguments ({files} = the input folder), text the error names,
#  expected exit code or None for any non-zero)
CASES: list[tuple[str, Setup, list[str], str, int | None]] = [
    # usage errors the argument parser finds
    ("unknown-command", _nothing, ["bogus"], "'bogus'", 2),
    ("unknown-option", _nothing, ["status", "--nope"], "--nope", 2),
    ("jobs-not-integer", _nothing, ["run", "-j", "x"], "'x'", 2),
    ("missing-required-option", _nothing, ["import", "{files}/flat.csv"], "--unit", 2),
    # the project
    ("no-pipeline-yaml", _remove("pipeline.yaml"), ["status"], "pipeline.yaml", 2),
    ("pipeline-yaml-binary", _write("pipeline.yaml", b"\x00\xff\xfe"), ["run"], "pipeline.yaml", 2),
    (
        "pipeline-yaml-invalid",
        _write("pipeline.yaml", b"stages: [\n"),
        ["dag"],
        "pipeline.yaml:",
        2,
    ),
    ("unknown-stage", _edit("uses: fit.axis", "uses: fit.axxis"), ["status"], "fit.axxis", 2),
    (
        "bad-param-value",
        _edit("  segment:\n", "  segment:\n    params: {window_s: -1}\n"),
        ["run", "--dry-run"],
        "window_s",
        2,
    ),
    (
        "unknown-param",
        _edit("  segment:\n", "  segment:\n    params: {windw_s: 1}\n"),
        ["status"],
        "windw_s",
        2,
    ),
    ("unknown-target", _nothing, ["run", "nosuch"], "nosuch", 2),
    ("jobs-zero", _nothing, ["run", "-j", "0"], "-j 0", 2),
    ("unknown-executor", _nothing, ["run", "--executor", "threads"], "threads", 2),
    ("show-unknown-instance", _nothing, ["show", "nosuch@sim-0001"], "nosuch@sim-0001", 2),
    (
        "lock-invalid-yaml-run",
        _write("pipeline.lock", b"instances: [\n"),
        ["run"],
        "pipeline.lock",
        2,
    ),
    (
        "lock-binary-status",
        _write("pipeline.lock", b"\x00\xff\xfe"),
        ["status"],
        "pipeline.lock",
        2,
    ),
    ("lock-not-a-lock-gc", _write("pipeline.lock", b"- 1\n"), ["gc"], "pipeline.lock", 2),
    (
        "lock-invalid-registry",
        _write("pipeline.lock", b"instances: [\n"),
        ["registry"],
        "pipeline.lock",
        2,
    ),
    (
        "reports-not-a-folder",
        _chain(_remove("reports"), _write("reports", b"x")),
        ["run"],
        "reports",
        2,
    ),
    ("init-existing-project", _nothing, ["init", "."], "pipeline.yaml", 2),
    ("init-under-a-file", _nothing, ["init", "pipeline.yaml/sub"], "pipeline.yaml", None),
    # import and units
    (
        "import-missing-file",
        _nothing,
        ["import", "{files}/nofile.csv", "--format", "csv", "--unit", "u1", "--session", "s1"],
        "nofile.csv",
        2,
    ),
    (
        "import-directory",
        _nothing,
        ["import", "{files}", "--format", "csv", "--unit", "u1", "--session", "s1"],
        "is a directory",
        2,
    ),
    (
        "import-missing-columns",
        _nothing,
        ["import", "{files}/junk.csv", "--format", "csv", "--unit", "u1", "--session", "s1"],
        "junk.csv",
        2,
    ),
    (
        "import-corrupt-parquet",
        _nothing,
        [
            "import",
            "{files}/corrupt.parquet",
            "--format",
            "parquet",
            "--unit",
            "u1",
            "--session",
            "s1",
        ],
        "corrupt.parquet",
        2,
    ),
    (
        "import-unknown-format",
        _nothing,
        ["import", "{files}/flat.csv", "--format", "xls", "--unit", "u1", "--session", "s1"],
        "'xls'",
        2,
    ),
    (
        "import-bad-unit-id",
        _nothing,
        ["import", "{files}/flat.csv", "--format", "csv", "--unit", "../u", "--session", "s1"],
        "'../u'",
        2,
    ),
    (
        "import-bad-time-unit",
        _nothing,
        [
            "import",
            "{files}/flat.csv",
            "--format",
            "csv",
            "--unit",
            "u1",
            "--session",
            "s1",
            "--time-unit",
            "weeks",
        ],
        "'weeks'",
        2,
    ),
    (
        "import-negative-rate",
        _nothing,
        [
            "import",
            "{files}/flat.csv",
            "--format",
            "csv",
            "--unit",
            "u1",
            "--session",
            "s1",
            "--sample-rate",
            "-5",
        ],
        "--sample-rate",
        2,
    ),
    (
        "import-bad-date",
        _nothing,
        [
            "import",
            "{files}/flat.csv",
            "--format",
            "csv",
            "--unit",
            "u1",
            "--session",
            "s1",
            "--date",
            "yesterday",
        ],
        "'yesterday'",
        2,
    ),
    (
        "import-unknown-protocol",
        _nothing,
        [
            "import",
            "{files}/flat.csv",
            "--format",
            "csv",
            "--unit",
            "u1",
            "--session",
            "s1",
            "--protocol",
            "nosuch",
        ],
        "'nosuch'",
        2,
    ),
    (
        "import-existing-session",
        _write("datasets/u1/s1/keep.txt", b"keep"),
        ["import", "{files}/flat.csv", "--format", "csv", "--unit", "u1", "--session", "s1"],
        "--force",
        2,
    ),
    (
        "import-missing-project",
        _nothing,
        [
            "import",
            "{files}/flat.csv",
            "--format",
            "csv",
            "--unit",
            "u1",
            "--session",
            "s1",
            "--project",
            "missing/proj",
        ],
        "missing/proj",
        2,
    ),
    ("units-missing-project", _nothing, ["units", "--project", "missing"], "missing", 2),
    # simulate and protocols
    ("simulate-unknown-preset", _nothing, ["simulate", "out", "--preset", "nosuch"], "'nosuch'", 2),
    ("simulate-unknown-protocol", _nothing, ["simulate", "out", "-p", "nosuch"], "'nosuch'", 2),
    (
        "simulate-broken-protocol",
        _nothing,
        ["simulate", "out", "-p", "{files}/broken.yaml"],
        "broken.yaml",
        2,
    ),
    ("simulate-zero-units", _nothing, ["simulate", "out", "--units", "0"], "--units", 2),
    (
        "simulate-bad-temperatures",
        _nothing,
        ["simulate", "out", "--temperatures", "10,x"],
        "'x'",
        2,
    ),
    (
        "simulate-negative-mount-error",
        _nothing,
        ["simulate", "out", "--mount-error", "-1"],
        "--mount-error",
        2,
    ),
    ("simulate-into-a-file", _nothing, ["simulate", "pipeline.yaml"], "pipeline.yaml", 2),
    ("protocols-show-unknown", _nothing, ["protocols", "show", "nosuch"], "'nosuch'", 2),
    # calibrate
    (
        "calibrate-missing-file",
        _nothing,
        ["calibrate", "{files}/nofile.csv", "--protocol", "eighteen_position"],
        "nofile.csv",
        2,
    ),
    (
        "calibrate-unknown-suffix",
        _nothing,
        ["calibrate", "{files}/recording.json", "--protocol", "eighteen_position"],
        ".json",
        2,
    ),
    (
        "calibrate-missing-columns",
        _nothing,
        ["calibrate", "{files}/junk.csv", "--protocol", "eighteen_position"],
        "junk.csv",
        2,
    ),
    (
        "calibrate-unknown-method",
        _nothing,
        ["calibrate", "{files}/flat.csv", "--protocol", "eighteen_position", "--method", "svd"],
        "'svd'",
        2,
    ),
    (
        "calibrate-bad-raw-units",
        _nothing,
        ["calibrate", "{files}/flat.csv", "--protocol", "eighteen_position", "--raw-units", "acc"],
        "--raw-units",
        2,
    ),
    (
        "calibrate-missing-rate-file",
        _nothing,
        [
            "calibrate",
            "{files}/flat.csv",
            "--protocol",
            "eighteen_position",
            "--rate-file",
            "{files}/nofile.csv",
        ],
        "nofile.csv",
        2,
    ),
    (
        "calibrate-one-pose",
        _nothing,
        ["calibrate", "{files}/flat.csv", "--protocol", "eighteen_position"],
        "flat.csv",
        2,
    ),
    # fleet
    ("registry-not-run", _nothing, ["registry"], "strapcal run", 2),
    ("registry-bad-since", _nothing, ["registry", "--since", "last-week"], "'last-week'", 2),
    ("audit-bad-alpha", _nothing, ["audit", "--alpha", "2"], "--alpha", 2),
    (
        "export-thermal-bad-format",
        _nothing,
        ["export-thermal", "sim-0001", "--format", "csv"],
        "'csv'",
        2,
    ),
]


def _run_case(
    example: Path, files: Path, work: Path, setup: Setup, args: list[str]
) -> tuple[subprocess.CompletedProcess[str], dict[str, str], dict[str, str]]:
    """Copy the example, apply ``setup``, run the CLI: (result, snapshot before, after)."""
    project = work / "proj"
    shutil.copytree(example, project)
    setup(project)
    before = _snapshot(project)
    res = _cli([a.replace("{files}", str(files)) for a in args], cwd=project)
    return res, before, _snapshot(project)


@pytest.fixture(scope="module")
def outcomes(
    example: Path, files: Path, tmp_path_factory: pytest.TempPathFactory
) -> dict[str, tuple[subprocess.CompletedProcess[str], dict[str, str], dict[str, str]]]:
    """Every case, run two at a time (each CLI start costs about a second)."""
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=2) as pool:
        futures = {
            cid: pool.submit(_run_case, example, files, tmp_path_factory.mktemp(cid), s, a)
            for cid, s, a, _, _ in CASES
        }
        return {cid: f.result() for cid, f in futures.items()}


@pytest.mark.parametrize(
    ("case", "names", "code"), [pytest.param(i, n, c, id=i) for i, _, _, n, c in CASES]
)
def test_bad_input_gives_one_line_and_changes_nothing(
    outcomes: dict[str, tuple[subprocess.CompletedProcess[str], dict[str, str], dict[str, str]]],
    case: str,
    names: str,
    code: int | None,
) -> None:
    res, before, after = outcomes[case]
    lines = res.stderr.splitlines()
    assert res.returncode != 0, res.stderr
    if code is not None:
        assert res.returncode == code, res.stderr
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("error: "), res.stderr
    assert names in lines[0], res.stderr
    assert "Traceback" not in res.stderr + res.stdout
    assert after == before


def test_interrupted_run_keeps_the_lock_consistent_and_the_next_run_completes(
    example: Path, tmp_path: Path
) -> None:
    import pyarrow.parquet as pq
    import yaml

    project = tmp_path / "proj"
    shutil.copytree(example, project)
    proc = subprocess.Popen(
        [*CLI, "run", "segment", "-j", "1"],
        cwd=project,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    # interrupt once the first stage has stored its output, i.e. in the middle of the run
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if any((project / "stages" / "simulate").rglob("*.parquet")):
            break
        time.sleep(0.05)
    if proc.poll() is not None:
        pytest.skip("the run finished before it could be interrupted")
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: interrupted"), err
    # whatever was stored is whole: every cached object reads back
    for obj in (project / "stages").rglob("*.parquet"):
        pq.read_table(obj)
    lock_path = project / "pipeline.lock"
    if lock_path.exists():
        lock = yaml.safe_load(lock_path.read_text())
        for entry in lock["instances"].values():
            for digest in entry["outputs"].values():
                objs = list((project / "stages").rglob(f"{digest}.*"))
                assert objs and hashlib.sha256(objs[0].read_bytes()).hexdigest() == digest
    res = _cli(["run", "segment", "-j", "1"], cwd=project)
    assert res.returncode == 0, res.stderr
    lock = yaml.safe_load(lock_path.read_text())
    assert {"simulate@sim-0001", "segment@sim-0001"} <= set(lock["instances"])
    for iid in ("simulate@sim-0001", "segment@sim-0001"):
        for digest in lock["instances"][iid]["outputs"].values():
            (obj,) = (project / "stages").rglob(f"{digest}.*")
            assert hashlib.sha256(obj.read_bytes()).hexdigest() == digest
    status = _cli(["status", "segment"], cwd=project)
    assert status.returncode == 0 and "stale" not in status.stdout, status.stdout


def test_usage_error_points_at_the_command_help(tmp_path: Path) -> None:
    res = _cli(["run", "--jobs", "many"], cwd=tmp_path)
    assert res.returncode == 2
    assert res.stderr.splitlines() == [
        "error: strapcal run: Invalid value for '-j' / '--jobs': 'many' is not a valid integer "
        "(see 'strapcal run --help')"
    ]
