"""A channel clipped at a rail (constant within its poses) is named, not an internal error.

It used to fail as "sigma must be positive finite standard errors of shape (13, 3)": the
constant segments had zero spread, hence zero standard errors. Through the CLI, on a simulated
18-position recording whose acc_x was clipped as a sensor without declared rails would be.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import polars as pl
import pytest
import yaml

from engine_plugins.projects import cli

SESSION = "eighteen_position"


@pytest.fixture(scope="module")
def clipped(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """datasets/u1/s1 of a fresh project, acc_x clipped to its 30-70 % quantiles."""
    tmp = tmp_path_factory.mktemp("clipped")
    sim = cli(None, "simulate", "-p", SESSION, "--units", "1", str(tmp / "sim"))
    assert sim.returncode == 0, sim.stderr
    src = tmp / "sim" / "sim-0001" / SESSION
    root = tmp / "proj"
    assert cli(None, "init", str(root)).returncode == 0
    dest = root / "datasets" / "u1" / "s1"
    shutil.copytree(src, dest)
    df = pl.read_parquet(dest / "samples.parquet")
    lo, hi = df["acc_x"].quantile(0.3), df["acc_x"].quantile(0.7)
    df.with_columns(pl.col("acc_x").clip(lo, hi)).write_parquet(dest / "samples.parquet")
    doc = yaml.safe_load((dest / "session.yaml").read_text())
    doc["unit"], doc["session"] = "u1", "s1"
    doc["content_hashes"].pop("samples.parquet")  # the samples were edited on purpose
    (dest / "session.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
    return root


def test_run_names_the_clipped_channel_and_its_poses(clipped: Path) -> None:
    proc = cli(clipped, "run", "-q", "-j", "1")
    assert proc.returncode == 1
    assert "sigma must be positive" not in proc.stderr and "Traceback" not in proc.stderr
    (line,) = [ln for ln in proc.stderr.splitlines() if "acc_triad@u1" in ln]
    assert "zero spread on acc_x" in line and "clipped at a rail" in line, line
    assert "s1/-x up" in line and "--bits/--signed" in line, line


def test_calibrate_says_the_same(clipped: Path) -> None:
    samples = clipped / "datasets" / "u1" / "s1" / "samples.parquet"
    proc = cli(None, "calibrate", str(samples), "--protocol", SESSION, "--sensor-model",
               "adxl202_adxrs150")  # fmt: skip
    assert proc.returncode != 0
    assert "sigma must be positive" not in proc.stderr
    assert "zero spread on acc_x" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
