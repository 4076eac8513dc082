"""The certificate from the real upstream stages: simulate -> segment -> fits -> report.unit."""

from __future__ import annotations

import html
from typing import Any

import polars as pl
import pytest

from strapcal.pipeline.registry import StageContext, get_stage
from strapcal.report._common import fmt_se

UNIT = "sim-0001"


def _run(name: str, inputs: dict[str, Any], **params: Any) -> dict[str, Any]:
    spec = get_stage(name)
    ctx = StageContext(unit=UNIT, inputs=inputs, units=(UNIT,))
    return dict(spec.func(ctx, spec.params(**params)))


@pytest.fixture(scope="module")
def chain() -> dict[str, pl.DataFrame]:
    sim = _run("sim.simulate", {}, sample_rate_hz=100.0)
    base = {"sessions": sim["sessions"]}
    seg = _run("segment.detect", {**base, "samples": sim["samples"]})
    up = {**base, "segments": seg["segments"]}
    axis = _run("fit.axis", up)
    acc = _run("fit.acc_triad", {**up, "axis": axis["coefficients"]})
    gyr = _run(
        "fit.gyr_triad", {**up, "axis": axis["coefficients"], "acc_triad": acc["coefficients"]}
    )
    return {
        "sessions": sim["sessions"],
        "segments": seg["segments"],
        "samples": sim["samples"],
        "truth": sim["truth"],
        "axis_coefficients": axis["coefficients"],
        "axis_points": axis["points"],
        "acc_coefficients": acc["coefficients"],
        "gyr_coefficients": gyr["coefficients"],
        "acc_residuals": acc["residuals"],
        "gyr_residuals": gyr["residuals"],
    }


def test_certificate_from_the_upstream_stages(chain: dict[str, pl.DataFrame]) -> None:
    from strapcal.report import ReportParams

    spec = get_stage("report.unit")
    ctx = StageContext(unit=UNIT, inputs=chain, units=(UNIT,))
    doc = spec.func(ctx, ReportParams())["html"]
    assert spec.func(ctx, ReportParams())["html"] == doc
    text = html.unescape(doc.decode())
    for sec in ("provenance", "acc", "gyr", "residuals", "noise", "timeline"):
        assert f'<section id="{sec}">' in text
    assert "Table 1:" in text and "Table 4: Gyro triad" in text
    # the certified triad values are the fit's own, cell for cell
    acc = chain["acc_coefficients"].filter(pl.col("method") == "triad_lm")
    for r in acc.iter_rows(named=True):
        if r["observable"]:
            assert f">{fmt_se(r['value'], r['se'])}<" in text, r["parameter"]
    # both residual kinds the triad stages write are told apart
    kinds = set(
        pl.concat([chain["acc_residuals"], chain["gyr_residuals"]])["residual_kind"].to_list()
    )
    for k in kinds:
        assert f"<td>{k}</td>" in text
    # every rejected segment of the detector is listed with its reason
    rejected = chain["segments"].filter(pl.col("rejected").is_not_null())
    for why in set(rejected["rejected"].to_list()):
        assert why in text
