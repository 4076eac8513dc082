"""The fleet report: links, distributions, outliers (robust z), drift audit, escaping, stage."""

from __future__ import annotations

import html
import re
from typing import Any

import numpy as np
import polars as pl
import pytest

from strapcal.pipeline.registry import Blob, StageContext, get_stage
from strapcal.report import ReportParams, render_fleet_report, robust_z
from strapcal.report.demo import demo_fleet_coefficients

N_UNITS = 60
PLANT_UNIT = "imu-0017"


@pytest.fixture(scope="module")
def fleet() -> dict[str, pl.DataFrame]:
    d = demo_fleet_coefficients(n_units=N_UNITS, seed=9)
    co = d["coefficients"].with_columns(
        pl.when(
            (pl.col("unit") == PLANT_UNIT)
            & (pl.col("sensor") == "acc")
            & (pl.col("parameter") == "b_y")
        )
        .then(3.0)  # 15 sigma of the fleet's 0.2 m/s^2 spread
        .otherwise(pl.col("value"))
        .alias("value")
    )
    return {"sessions": d["sessions"], "acc_coefficients": co}


def render(inputs: dict[str, Any], units: tuple[str, ...] = (), **params: Any) -> bytes:
    return render_fleet_report(units=units, inputs=inputs, params=ReportParams(**params))


def outlier_rows(doc: bytes) -> list[tuple[str, str]]:
    text = doc.decode()
    if 'id="outlier-table"' not in text:
        return []
    part = text.split('id="outlier-table"', 1)[1].split("</table>", 1)[0]
    return [
        (html.unescape(u), html.unescape(w))
        for u, w in re.findall(
            r'<tr class="fail"><td><a href="[^"]*">([^<]*)</a></td><td>([^<]*)</td>', part
        )
    ]


def test_links_every_unit_including_one_without_data(fleet: dict[str, pl.DataFrame]) -> None:
    units = tuple(f"imu-{i:04d}" for i in range(N_UNITS)) + ("imu-9999",)
    doc = render(fleet, units=units).decode()
    for u in units:
        assert f'<a href="{u}.html">{u}</a>' in doc
    assert re.search(
        r'imu-9999</a></td><td class="num">0</td><td>-</td><td class="status">FAIL', doc
    )
    assert "no coefficients" in doc


def test_planted_outlier_is_flagged_by_the_robust_z(fleet: dict[str, pl.DataFrame]) -> None:
    doc = render(fleet)
    rows = outlier_rows(doc)
    assert (PLANT_UNIT, "acc triad_lm b_y") in rows
    # every flag agrees with an independent robust z over the same values
    co = fleet["acc_coefficients"].filter(pl.col("value").is_not_null())
    expected = set()
    for (sensor, method, p), grp in co.group_by(["sensor", "method", "parameter"]):
        x = grp["value"].to_numpy()
        med = np.median(x)
        mad = np.median(np.abs(x - med))
        z = 0.6745 * (x - med) / mad
        expected |= {
            (u, f"{sensor} {method} {p}")
            for u, zi in zip(grp["unit"], z, strict=True)
            if abs(zi) > 3.5
        }
    assert set(rows) == expected
    assert "No drift audit: the audit input is absent" in doc.decode()


def test_robust_z() -> None:
    x = np.array([10.0, 11.0, 9.0, 10.5, 9.5, 30.0])
    med = 10.25
    mad = np.median(np.abs(x - med))
    np.testing.assert_allclose(robust_z(x), 0.6745 * (x - med) / mad)
    # MAD of zero falls back to the mean absolute deviation
    y = np.array([1.0, 1.0, 1.0, 1.0, 5.0])
    np.testing.assert_allclose(robust_z(y)[-1], 4.0 / (1.253314 * 0.8))
    assert not robust_z(np.ones(4)).any()


def test_audit_input_replaces_the_computed_outliers(fleet: dict[str, pl.DataFrame]) -> None:
    audit = pl.DataFrame(
        {
            "unit": ["imu-0003", "imu-0004"],
            "parameter": ["acc.triad_lm.b_x", "acc.triad_lm.b_z"],
            "value": [0.31, 0.02],
            "z": [4.2, 0.3],
            "flagged": [True, False],
            "reason": ["drifted 0.25 m/s^2 since 2026-01", None],
        }
    )
    doc = render({**fleet, "audit": audit})
    assert outlier_rows(doc) == [("imu-0003", "acc.triad_lm.b_x")]
    text = doc.decode()
    assert "No drift audit" not in text and "drifted 0.25 m/s^2 since 2026-01" in text
    assert "Source: the drift audit" in text


def test_distributions_have_one_figure_per_observable_parameter(
    fleet: dict[str, pl.DataFrame],
) -> None:
    doc = render(fleet).decode()
    obs = fleet["acc_coefficients"].filter(pl.col("observable"))
    n_params = obs.select(["sensor", "method", "parameter"]).unique().height
    figs = doc.split('<section id="distributions">', 1)[1].split("</section>", 1)[0]
    assert figs.count("<svg") == n_params
    # summary statistics printed for a parameter match the data
    b_x = obs.filter((pl.col("sensor") == "gyr") & (pl.col("parameter") == "b_x"))["value"]
    assert f"gyr triad_lm b_x (deg/s): n = {N_UNITS}, median {float(b_x.median()):.6g}" in doc
    assert "unobservable in 60 unit(s)" not in doc  # unobservable parameters get no histogram


def test_latest_session_per_unit_is_used(fleet: dict[str, pl.DataFrame]) -> None:
    co = fleet["acc_coefficients"]
    old = co.filter(pl.col("unit") == "imu-0001").with_columns(
        pl.lit("s0").alias("session"), pl.lit(99.0).alias("value")
    )
    sess = fleet["sessions"]
    old_sess = sess.filter(pl.col("unit") == "imu-0001").with_columns(
        pl.lit("s0").alias("session"), pl.lit("2025-01-01").alias("date")
    )
    base = outlier_rows(render(fleet))
    doc = render(
        {"sessions": pl.concat([sess, old_sess]), "acc_coefficients": pl.concat([co, old])}
    )
    assert outlier_rows(doc) == base  # the older session's 99.0 values are not used
    newer = old_sess.with_columns(pl.lit("2027-01-01").alias("date"))
    doc = render({"sessions": pl.concat([sess, newer]), "acc_coefficients": pl.concat([co, old])})
    assert ("imu-0001", "acc triad_lm b_x") in outlier_rows(doc)  # now the latest: flagged


def test_fleet_verdicts_include_failed_stages_and_limits(fleet: dict[str, pl.DataFrame]) -> None:
    failures = pl.DataFrame(
        {"unit": ["imu-0002"], "stage": ["segment"], "error": ["no static pose"]}
    )
    doc = render({**fleet, "failures": failures}, limits={"max_abs_bias_acc": 2.0}).decode()
    assert re.search(r"imu-0002</a>.*?FAIL.*?stage segment: no static pose", doc)
    assert re.search(rf"{PLANT_UNIT}</a>.*?FAIL.*?1 limit check\(s\) failed", doc)


def test_a_failed_fleet_stage_is_named(fleet: dict[str, pl.DataFrame]) -> None:
    failures = pl.DataFrame(
        {
            "unit": [None, "imu-0002"],
            "stage": ["registry", "segment"],
            "error": ["FitError: two rows for unit imu-0003 <contradict>", "no static pose"],
        },
        schema={"unit": pl.String, "stage": pl.String, "error": pl.String},
    )
    doc = render({**fleet, "failures": failures}).decode()
    assert "1 fleet stage(s) failed" in doc
    section = doc[doc.index('<section id="fleet-failures">') :]
    section = section[: section.index("</section>")]
    assert re.search(
        r"<td>registry</td><td>FitError: two rows for unit imu-0003 &lt;contradict&gt;", section
    )
    assert "segment" not in section  # a unit's failure stays in that unit's row
    assert re.search(r"imu-0002</a>.*?FAIL.*?stage segment: no static pose", doc)
    assert 'id="fleet-failures"' not in render(fleet).decode()


def test_deterministic_and_escaped(fleet: dict[str, pl.DataFrame]) -> None:
    evil = "<script>alert(1)</script>"
    inputs = {
        k: v.with_columns(
            pl.when(pl.col("unit") == PLANT_UNIT)
            .then(pl.lit(evil))
            .otherwise(pl.col("unit"))
            .alias("unit")
        )
        for k, v in fleet.items()
    }
    a = render(inputs)
    shuffled = {k: v.sample(fraction=1.0, shuffle=True, seed=3) for k, v in inputs.items()}
    assert render(shuffled) == a
    text = a.decode()
    assert "<script" not in text.lower()
    assert "&lt;script&gt;alert(1)&lt;/script&gt;</a>" in text
    assert 'href="%3Cscript%3Ealert%281%29%3C%2Fscript%3E.html"' in text
    assert (evil, "acc triad_lm b_y") in outlier_rows(a)


def test_fleet_stage(fleet: dict[str, pl.DataFrame]) -> None:
    spec = get_stage("report.fleet")
    assert spec.scope == "fleet" and spec.outputs == {"html": Blob(".html")}
    assert {"audit", "failures", "acc_coefficients"} <= set(spec.optional_inputs)
    units = tuple(sorted(set(fleet["sessions"]["unit"].to_list())))
    out = spec.func(StageContext(unit=None, inputs=fleet, units=units), ReportParams())
    assert out == {"html": render(fleet, units=units)}


def test_empty_fleet_says_so() -> None:
    doc = render({"sessions": demo_fleet_coefficients(n_units=2)["sessions"]}).decode()
    assert "No coefficients: no unit has an estimated coefficient." in doc
    assert doc.count('class="status">FAIL') == 2


def test_registry_and_full_audit_tables_are_read(fleet: dict[str, pl.DataFrame]) -> None:
    co = fleet["acc_coefficients"]
    registry = (
        co.join(
            fleet["sessions"].select(["unit", "session", "date", "source_hash"]),
            on=["unit", "session"],
        )
        .with_columns(pl.lit("fit.acc_triad").alias("source"))
        .drop("observable")
    )
    doc = render({"sessions": fleet["sessions"], "registry": registry})
    assert (PLANT_UNIT, "acc triad_lm b_y") in outlier_rows(doc)
    audit = pl.DataFrame(
        {
            "unit": ["imu-0003"],
            "session": ["s1"],
            "sensor": ["acc"],
            "method": ["triad_lm"],
            "parameter": ["b_x"],
            "check": ["drift"],
            "value": [0.31],
            "reference": [0.05],
            "z": [4.2],
            "flagged": [True],
            "reason": ["moved 0.26 m/s^2 since the last session"],
        }
    )
    doc = render({**fleet, "audit": audit})
    assert outlier_rows(doc) == [("imu-0003", "acc triad_lm b_x drift")]


def test_per_unit_drift_verdicts_of_the_audit_are_shown(fleet: dict[str, pl.DataFrame]) -> None:
    from strapcal.audit import audit_fleet, build_registry

    co, sess = fleet["acc_coefficients"], fleet["sessions"]
    # an earlier session per unit with the same values; the planted unit's biases moved by 20 se
    earlier = co.with_columns(
        pl.lit("s0").alias("session"),
        pl.when((pl.col("unit") == "imu-0004") & pl.col("parameter").str.starts_with("b_"))
        .then(pl.col("value") - 20 * pl.col("se"))
        .otherwise(pl.col("value"))
        .alias("value"),
    )
    sess0 = sess.with_columns(pl.lit("s0").alias("session"), pl.lit("2025-01-01").alias("date"))
    reg = build_registry({"fit.acc_triad": pl.concat([earlier, co])}, pl.concat([sess0, sess]))
    audit = audit_fleet(reg)
    text = render({**fleet, "audit": audit}).decode()
    table = text.split('id="drift-table"', 1)[1].split("</table>", 1)[0]
    drifted = re.findall(r'<tr class="fail"><td><a href="[^"]*">([^<]*)</a></td><td>yes', table)
    assert drifted == ["imu-0004"]
    assert "acc triad_lm biases (history" in table
    assert f"1 of {N_UNITS} units drifted" in text and "alpha = 0.01" in text
    assert '<td class="drift">drift</td>' in text and '<td class="drift">no drift</td>' in text
    # the audit's flagged rows are the outliers: the planted unit's biases among them
    assert ("imu-0004", "acc triad_lm b_x history") in outlier_rows(text.encode())
