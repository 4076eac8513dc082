"""The pipeline and ``strapcal calibrate`` are one calibration: same recording, same numbers.

For every shipped protocol a simulated recording is written once as a project session (and run
through ``ingest -> segment -> fit`` stages by the real engine) and once as a plain file given to
``strapcal calibrate --json`` (a real subprocess-free CLI call). Coefficients and standard errors
must agree to 1e-9 relative; where a protocol cannot calibrate a triad, both paths must fail, each
with a one-line reason.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import polars as pl
import pytest
from typer.testing import CliRunner

import strapcal.api as api
from strapcal import protocols
from strapcal.cli import app
from strapcal.sim import draw_unit, get_preset, simulate_session
from strapcal.sim.io import write_session

#: protocol -> (sim preset, fit stages of the pipeline, protocol of a paired acc session or None)
CASES: dict[str, tuple[str, tuple[str, ...], str | None]] = {
    "eighteen_position": ("paper", ("acc_triad",), None),
    "eighteen_rate": ("paper", ("acc_triad", "gyr_triad"), "eighteen_position"),
    "paper_rate_table": ("paper", ("acc_triad", "gyr_triad"), "eighteen_position"),
    "ferraris": ("consumer_mems", ("ferraris",), None),
    "handheld": ("consumer_mems", ("handheld",), None),
    "thermal_plateaus": ("paper", ("acc_triad",), None),
    "paper_tilt_sweep": ("paper", ("acc_triad",), None),
    "thermal_ramp": ("paper", ("acc_triad",), None),
}

_STAGES = {
    "acc_triad": """
  acc_triad:
    uses: fit.acc_triad
    foreach: units
    params: {{sessions: [{acc}]}}
    deps: {{segments: segment.segments, sessions: ingest.sessions}}""",
    "gyr_triad": """
  gyr_triad:
    uses: fit.gyr_triad
    foreach: units
    params: {{sessions: [{rate}]}}
    deps: {{segments: segment.segments, sessions: ingest.sessions,
            acc_triad: acc_triad.coefficients, acc_covariance: acc_triad.covariance}}""",
    "ferraris": """
  ferraris:
    uses: fit.ferraris
    foreach: units
    params: {{sessions: [s1]}}
    deps: {{samples: ingest.samples, segments: segment.segments, sessions: ingest.sessions}}""",
    "handheld": """
  handheld:
    uses: fit.handheld
    foreach: units
    params: {{sessions: [s1]}}
    deps: {{samples: ingest.samples, segments: segment.segments, sessions: ingest.sessions}}""",
}


#: Shipped protocols that calibrate nothing: a long static noise recording (its terms come from
#: ``strapcal noise`` and the noise stage, tested in tests/test_noise_*.py).
NOT_CALIBRATING = frozenset({"allan_static"})


def test_every_shipped_protocol_has_a_case() -> None:
    assert set(CASES) == set(protocols.names()) - NOT_CALIBRATING
    assert set(protocols.names()) >= NOT_CALIBRATING


def _project(root: Path, stages: tuple[str, ...], *, acc: str, rate: str) -> None:
    body = "".join(_STAGES[s].format(acc=acc, rate=rate) for s in stages)
    (root / "pipeline.yaml").write_text(
        f"""schema: 1
project: one-core
units: [imu-1]
stages:
  ingest:
    uses: ingest.datasets
    foreach: units
  segment:
    uses: segment.detect
    foreach: units
    deps: {{samples: ingest.samples, sessions: ingest.sessions}}
{body}
"""
    )


def _session(root: Path, truth, name: str, session: str) -> tuple[Path, float, str]:
    proto = protocols.get(name)
    sim = simulate_session(truth, proto, session=session, seed=11)
    path = write_session(root / "datasets", sim)
    flat = root / f"{session}.parquet"
    pl.read_parquet(path / "samples.parquet").drop("step").write_parquet(flat)
    return flat, float(sim.meta.sample_rate_hz), sim.meta.sensor_model


def _rows(doc: dict) -> dict[tuple[str, str, str], tuple[float | None, float | None]]:
    return {
        (c["sensor"], c["method"], c["parameter"]): (c["value"], c["se"])
        for c in doc["coefficients"]
    }


def _close(a: float | None, b: float | None) -> bool:
    if a is None or b is None:
        return a is b
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-15)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(CASES))
def test_pipeline_and_command_give_identical_coefficients(tmp_path: Path, name: str) -> None:
    preset, stages, acc_protocol = CASES[name]
    truth = draw_unit(get_preset(preset), unit="imu-1", seed=3)
    main, rate_hz, model = _session(tmp_path, truth, name, "s1")
    acc_file = None
    if acc_protocol is not None:
        acc_file, _, _ = _session(tmp_path, truth, acc_protocol, "s0")
    _project(tmp_path, stages, acc="s0" if acc_protocol else "s1", rate="s1")

    args = ["calibrate", str(acc_file or main), "--protocol", acc_protocol or name]
    args += ["--sensor-model", model, "--sample-rate", str(rate_hz), "--json"]
    if acc_protocol is not None:
        args += ["--rate-file", str(main), "--rate-protocol", name]
    res = CliRunner().invoke(app, args)

    report = api.run(project=tmp_path, executor="inline", keep_going=True, quiet=True)
    if res.exit_code != 0:  # the protocol cannot calibrate a triad: the pipeline must fail too
        assert len(res.stderr.strip().splitlines()) == 1, res.stderr
        assert report.failed, f"command failed ({res.stderr.strip()}) but the pipeline did not"
        return
    assert not report.failed, report.failed
    doc = json.loads(res.stdout)
    mine = _rows(doc)
    theirs: dict[tuple[str, str, str], tuple[float | None, float | None]] = {}
    for stage in stages:
        shown = api.show(project=tmp_path, instance=f"{stage}@imu-1", output="coefficients")
        for r in pl.read_parquet(shown.path).iter_rows(named=True):
            theirs[(r["sensor"], r["method"], r["parameter"])] = (r["value"], r["se"])
    assert theirs, "the pipeline wrote no coefficients"
    assert set(theirs) == set(mine)
    bad = {k: (mine[k], theirs[k]) for k in mine if not (_close(mine[k][0], theirs[k][0]) and _close(mine[k][1], theirs[k][1]))}  # fmt: skip
    assert not bad, bad
