"""The per-unit calibration certificate: content, escaping, determinism, missing data, stages."""

from __future__ import annotations

import html
import re
import xml.etree.ElementTree as ET
from html.parser import HTMLParser
from typing import Any

import numpy as np
import polars as pl
import pytest

from strapcal.errors import ConfigError
from strapcal.pipeline.registry import Blob, StageContext, get_stage
from strapcal.report import Limits, ReportParams, allan_deviation, render_unit_report
from strapcal.report.demo import demo_unit_inputs
from strapcal.report.svg import Series, fmt_tenths, nice_ticks, strip_histogram, xy_plot
from strapcal.schemas import COEFFICIENTS, SEGMENTS, SESSIONS

UNIT = "imu-042"
EVIL = "<script>alert(1)</script>"


class _Tables(HTMLParser):
    """Every <table> as (caption, rows of cell texts)."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: list[tuple[str, list[list[str]]]] = []
        self._cap: str | None = None
        self._rows: list[list[str]] | None = None
        self._cell: list[str] | None = None
        self._in_cap = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        if tag == "table":
            self._cap, self._rows = "", []
        elif tag == "caption":
            self._in_cap = True
        elif tag == "tr" and self._rows is not None:
            self._rows.append([])
        elif tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag: str) -> None:
        if tag == "table" and self._rows is not None:
            self.tables.append((self._cap or "", self._rows))
            self._rows = None
        elif tag == "caption":
            self._in_cap = False
        elif tag in ("td", "th") and self._cell is not None and self._rows:
            self._rows[-1].append("".join(self._cell).strip())
            self._cell = None

    def handle_data(self, data: str) -> None:
        if self._in_cap:
            self._cap = (self._cap or "") + data
        elif self._cell is not None:
            self._cell.append(data)


def tables(doc: bytes) -> list[tuple[str, list[list[str]]]]:
    p = _Tables()
    p.feed(doc.decode())
    return p.tables


def table(doc: bytes, caption_start: str) -> list[list[str]]:
    found = [rows for cap, rows in tables(doc) if cap.strip().startswith(caption_start)]
    assert found, f"no table captioned {caption_start!r}: {[c for c, _ in tables(doc)]}"
    return found[0]


def row(rows: list[list[str]], first: str) -> list[str]:
    for r in rows:
        if r and r[0] == first:
            return r
    raise AssertionError(f"no row {first!r} in {rows}")


def _set(frame: pl.DataFrame, *, where: dict[str, str], **values: Any) -> pl.DataFrame:
    cond = pl.lit(True)
    for k, v in where.items():
        cond = cond & (pl.col(k) == v)
    return frame.with_columns(
        [pl.when(cond).then(pl.lit(v)).otherwise(pl.col(k)).alias(k) for k, v in values.items()]
    )


@pytest.fixture(scope="module")
def base() -> dict[str, pl.DataFrame]:
    inputs = demo_unit_inputs(unit=UNIT, seed=5, n_sessions=2, n_segments=40, n_samples=16_000)
    # plant paper-like values whose cells the tests read back
    ax = inputs["axis_coefficients"]
    ax = _set(ax, where={"sensor": "acc", "parameter": "S_f_x"}, value=0.12482, se=0.00013)
    ax = _set(ax, where={"sensor": "acc", "parameter": "b_raw_y"}, value=0.4767, se=0.00021)
    ax = _set(ax, where={"sensor": "gyr", "parameter": "S_f_z"}, value=0.01263, se=0.000011)
    inputs["axis_coefficients"] = ax
    acc = inputs["acc_coefficients"]
    w = {"method": "triad_lm"}
    acc = _set(acc, where={**w, "parameter": "b_y"}, value=0.3976, se=0.0021)
    acc = _set(acc, where={**w, "parameter": "theta_xy"}, value=0.0094, se=0.00031)
    acc = _set(acc, where={"method": "paper_one_step", "parameter": "b_y"}, value=0.4419, se=0.0022)
    inputs["acc_coefficients"] = acc
    inputs["truth"] = _set(
        inputs["truth"], where={"sensor": "acc", "parameter": "b_y"}, value=0.3955
    )
    return inputs


def render(inputs: dict[str, Any], **params: Any) -> bytes:
    return render_unit_report(unit=UNIT, inputs=inputs, params=ReportParams(**params))


@pytest.fixture(scope="module")
def doc(base: dict[str, pl.DataFrame]) -> bytes:
    return render(base)


# ------------------------------------------------------------------ determinism


def test_same_inputs_give_identical_bytes(base: dict[str, pl.DataFrame], doc: bytes) -> None:
    assert render(base) == doc


def test_row_order_of_the_inputs_does_not_change_the_bytes(
    base: dict[str, pl.DataFrame], doc: bytes
) -> None:
    shuffled = {k: v.sample(fraction=1.0, shuffle=True, seed=11) for k, v in base.items()}
    assert any(not shuffled[k].equals(base[k]) for k in base)
    assert render(shuffled) == doc


def test_no_clock_and_no_network_resources(doc: bytes) -> None:
    text = doc.decode()
    assert "2026-03-02" in text  # the latest session date is the certificate date
    assert not re.search(r"(src|href)=\"(https?:)?//", text)
    assert "<link" not in text and "@import" not in text and "url(" not in text
    assert "<script" not in text.lower()


# ------------------------------------------------------------------ tables


def test_table1_shows_the_input_scale_and_bias_with_duty_cycle_percent(doc: bytes) -> None:
    t1 = table(doc, "Table 1:")
    x, y = row(t1, "x"), row(t1, "y")
    assert x[1] == "0.12482 ± 0.00013"
    assert y[2] == "0.4767 ± 0.00021"
    assert y[3] == "47.67 ± 0.021 %"


def test_table2_and_the_method_comparison_show_the_input_values(doc: bytes) -> None:
    t2 = table(doc, "Table 2: Accelerometer triad")
    assert row(t2, "y")[2] == "0.3976 ± 0.0021"
    # theta_xy sits in the y row, like the paper's layout
    assert row(t2, "y")[4:] == ["theta_xy", "0.0094 ± 0.00031"]
    cmp_ = table(doc, "Table 2 (all methods)")
    header = cmp_[0]
    b_y = row(cmp_, "b_y")
    assert b_y[header.index("triad_lm")] == "0.3976 ± 0.0021"
    assert b_y[header.index("paper_one_step")] == "0.4419 ± 0.0022"
    assert b_y[header.index("truth")] == "0.3955"
    assert b_y[-1] == f"{(0.3976 - 0.3955) / 0.0021:+.2f}"


def test_tables3_and_4_show_the_gyro_and_unobservable_angles_as_words(doc: bytes) -> None:
    t3 = table(doc, "Table 3:")
    assert row(t3, "z")[1] == "0.01263 ± 1.1e-05"
    t4 = table(doc, "Table 4: Gyro triad")
    x = row(t4, "x")
    assert x[5:] == ["phi_xy", "unobservable"]
    cmp_ = table(doc, "Table 4 (all methods)")
    for p in ("phi_xy", "phi_yx", "phi_zx"):
        r = row(cmp_, p)
        assert r[2:5] == ["unobservable"] * 3  # triad_lm, paper_one_step, box
        assert not re.search(r"\d", "".join(r[2:5]))


# ------------------------------------------------------------------ verdict


def test_default_limits_pass_and_unobservable_limits_are_not_checked(doc: bytes) -> None:
    assert 'id="verdict">PASS<' in doc.decode()
    checks = table(doc, "Checks")
    phi = [r for r in checks if r[3] == "phi_xy"]
    assert phi and phi[0][6] == "not checked"


def test_a_limit_violation_fails_the_unit_with_the_reason(base: dict[str, pl.DataFrame]) -> None:
    out = render(base, limits={"max_abs_bias_acc": 0.3})
    text = html.unescape(out.decode())
    assert 'id="verdict">FAIL<' in text
    assert "acc b_y (triad_lm, session s1) = 0.3976 m/s^2 exceeds the limit" in text
    checks = table(out, "Checks")
    assert checks[1][3] == "b_y" and checks[1][6] == "fail"  # failures are listed first


def test_residual_rms_limit(base: dict[str, pl.DataFrame]) -> None:
    res = base["acc_residuals"].filter(pl.col("method") == "triad_lm")
    rms = float(np.sqrt(np.mean(res["after"].to_numpy() ** 2)))
    ok = render(base, limits={"max_residual_rms_acc": rms * 1.01})
    bad = render(base, limits={"max_residual_rms_acc": rms * 0.99})
    assert 'id="verdict">PASS<' in ok.decode()
    assert "acc residual RMS after calibration (triad_lm, session s1)" in bad.decode()
    assert 'id="verdict">FAIL<' in bad.decode()


# ------------------------------------------------------------------ escaping


def test_every_user_string_is_escaped(base: dict[str, pl.DataFrame]) -> None:
    ev = dict(base)
    ev["sessions"] = base["sessions"].with_columns(
        pl.lit(EVIL).alias("operator"), pl.lit('<img src=x onerror="alert(2)">').alias("notes")
    )
    ev["segments"] = base["segments"].with_columns(
        pl.when(pl.col("rejected").is_not_null())
        .then(pl.lit("moved <script>alert(3)</script>"))
        .otherwise(None)
        .alias("rejected")
    )
    ev["failures"] = pl.DataFrame(
        {"unit": [EVIL], "stage": ["fit.triad"], "error": ["diverged <b>bold</b>"]}
    )
    for k, v in list(ev.items()):
        if "unit" in v.columns:
            ev[k] = v.with_columns(pl.lit(EVIL).alias("unit"))
    out = render_unit_report(unit=EVIL, inputs=ev, params=ReportParams(title="Cert <i>x</i>"))
    text = out.decode()
    assert "<script" not in text.lower()
    assert "<img" not in text and "<b>" not in text and "<i>" not in text
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in text
    assert "moved &lt;script&gt;alert(3)&lt;/script&gt;" in text
    assert "diverged &lt;b&gt;bold&lt;/b&gt;" in text
    # the evil unit's data was used (it is the unit's own), and the failure makes it FAIL
    assert 'id="verdict">FAIL<' in text
    assert "Table 1:" in text


# ------------------------------------------------------------------ sections and missing data

SECTIONS = (
    "provenance",
    "verdict-details",
    "acc",
    "gyr",
    "residuals",
    "observability",
    "temperature",
    "noise",
    "timeline",
)


def test_every_section_is_present(doc: bytes) -> None:
    text = doc.decode()
    for s in SECTIONS:
        assert f'<section id="{s}">' in text
    assert "No temperature model: no temperature model is part of this pipeline" in text
    assert "Fig. 6:" in text and "Fig. 11:" in text
    assert text.count("<svg") >= 6 + 6 + 2 + 2  # Figs. 6-11 (x2 panels), residuals, Allan


def test_provenance_lists_hashes_versions_operator_and_lock(base: dict[str, pl.DataFrame]) -> None:
    out = render(base, lock_hash="ab" * 32, versions={"cvxpy": "1.5.0"})
    text = out.decode()
    for h in base["sessions"]["source_hash"]:
        assert h in text
    soft = table(out, "Software and pipeline")
    assert row(soft, "pipeline.lock sha256")[1] == "ab" * 32
    assert row(soft, "cvxpy")[1] == "1.5.0"
    assert row(soft, "strapcal")[1]
    assert "A. Tester" in text


def test_failed_stage_and_missing_inputs_still_render_a_fail_report(
    base: dict[str, pl.DataFrame],
) -> None:
    inputs = {k: v for k, v in base.items() if k not in ("gyr_coefficients", "gyr_residuals")}
    inputs["acc_coefficients"] = base["acc_coefficients"].clear()
    inputs["failures"] = pl.DataFrame(
        {
            "unit": [UNIT],
            "stage": ["fit.triad_acc"],
            "error": ["no convergence after 50 iterations"],
        }
    )
    out = render(inputs)
    text = html.unescape(out.decode())
    assert 'id="verdict">FAIL<' in text
    assert "stage fit.triad_acc failed: no convergence after 50 iterations" in text
    assert "required input acc_coefficients has no rows for this unit" in text
    assert "required input gyr_coefficients not given to the report" in text
    assert "No acc triad fit." in text and "No gyr triad fit." in text
    assert "Table 1:" in text and '<section id="timeline">' in text  # the rest is rendered


def test_only_sessions_given(base: dict[str, pl.DataFrame]) -> None:
    out = render({"sessions": base["sessions"]})
    text = out.decode()
    assert 'id="verdict">FAIL<' in text
    for s in SECTIONS:
        assert f'<section id="{s}">' in text
    assert "Allan deviation not computed: the samples input not given to the report" in text
    assert "No timeline: the samples input not given to the report" in text


def test_an_input_breaking_its_contract_is_reported_not_raised(
    base: dict[str, pl.DataFrame],
) -> None:
    inputs = dict(base)
    inputs["gyr_coefficients"] = base["gyr_coefficients"].drop("se")
    out = render(inputs)
    inp = table(out, "Inputs of this report")
    r = row(inp, "gyr_coefficients")
    assert r[1] == "invalid" and "missing column 'se'" in r[3]
    assert 'id="verdict">FAIL<' in out.decode()


def test_too_little_static_data_states_the_allan_deviation_missing(
    base: dict[str, pl.DataFrame],
) -> None:
    text = render(base, allan_min_samples=10**7).decode()
    assert "Allan deviation not computed: too little static data (longest accepted static" in text
    assert "at least 10000000 samples are needed" in text


def test_no_temperature_channel_reason(base: dict[str, pl.DataFrame]) -> None:
    inputs = dict(base)
    inputs["segments"] = base["segments"].with_columns(
        pl.lit(None, dtype=pl.Float64).alias("temp_c")
    )
    text = render(inputs).decode()
    assert (
        "No temperature model: no temperature model is part of this pipeline (the recording"
        " has no temperature channel)." in text
    )


def test_temperature_model_section(base: dict[str, pl.DataFrame]) -> None:
    thermal = pl.DataFrame(
        {
            "unit": [UNIT] * 3,
            "sensor": ["acc"] * 3,
            "method": ["triad_lm"] * 3,
            "parameter": ["b_x"] * 3,
            "direction": ["all", "cooling", "heating"],
            "order": [1, 1, 1],
            "t_ref_c": [25.0] * 3,
            "t_min_c": [0.0] * 3,
            "t_max_c": [60.0] * 3,
            "coef": [[0.1, 0.002], [0.102, 0.002], [0.098, 0.002]],
            "coef_se": [[1e-4, 1e-5]] * 3,
            "residual_rms": [1e-4] * 3,
            "raw_rms": [0.03] * 3,
            "hysteresis": [0.004, None, None],
            "uom": ["m/s^2"] * 3,
        },
        schema_overrides={"order": pl.Int32},
    )
    out = render({**base, "thermal": thermal})
    text = out.decode()
    assert "No temperature model" not in text
    t = table(out, "Temperature model")
    all_row = [r for r in t if r[1] == "all"][0]
    assert all_row[3] == "a0 = 0.1 ± 0.0001, a1 = 0.002 ± 1e-05"
    assert all_row[4].startswith("0 to 60 degC")
    assert all_row[6] == "0.004 m/s^2"
    assert "acc triad_lm b_x vs temperature" in text


def test_timeline_marks_rejected_segments_with_reasons(
    base: dict[str, pl.DataFrame], doc: bytes
) -> None:
    rej = base["segments"].filter(pl.col("rejected").is_not_null()).sort(["session", "segment_id"])
    rows = table(doc, "Rejected segments")[1:]
    assert [(r[0], r[1], r[6]) for r in rows] == [
        (s, f"R{i}", why) for s, i, why in rej.select(["session", "segment_id", "rejected"]).rows()
    ]
    text = doc.decode()
    for _s, i in rej.select(["session", "segment_id"]).rows():
        assert f"segment {i} (" in text  # span tooltip
    n5 = rej.filter(pl.col("segment_id") == 5).height
    assert n5 and text.count(">R5</text>") == 3 * n5  # label on each panel: acc, gyr, temperature


# ------------------------------------------------------------------ noise


def test_allan_random_walk_of_white_noise() -> None:
    rng = np.random.default_rng(2)
    sigma, fs = 0.2, 200.0
    r = allan_deviation(
        channel="gyr_x", values=rng.normal(0, sigma, 200_000), rate_hz=fs, gyro=True
    )
    assert r.random_walk == pytest.approx(sigma / np.sqrt(fs) * 60.0, rel=0.03)
    assert r.bias_instability_bound  # white noise never reaches a floor
    # the curve follows sigma / sqrt(fs tau)
    np.testing.assert_allclose(r.adev[:8], sigma / np.sqrt(fs * r.taus[:8]), rtol=0.05)


def _flicker(rng: np.random.Generator, n: int, fs: float, h: float) -> np.ndarray:
    """Noise of one-sided PSD ``h / f`` (flicker), shaped in the frequency domain."""
    f = np.fft.rfftfreq(n, 1.0 / fs)
    amp = np.zeros(f.size)
    amp[1:] = np.sqrt(h / f[1:] * n * fs / 4.0)  # E|X_k|^2 = S(f_k) n fs / 2
    spec = amp * (rng.normal(size=f.size) + 1j * rng.normal(size=f.size))
    spec[-1] = spec[-1].real * np.sqrt(2.0)  # the Nyquist bin is real
    return np.fft.irfft(spec, n=n)


def test_allan_bias_instability_of_a_flicker_floor() -> None:
    # IEEE 952: a rate PSD of B^2 / (2 pi f) (two-sided, B^2 / (pi f) one-sided) has the Allan
    # floor sigma^2 = 2 ln2 B^2 / pi; white noise before it and a rate random walk
    # (K sqrt(tau / 3), crossing the floor at 1000 s) after it
    rng = np.random.default_rng(4)
    fs, n, b_true = 100.0, 2**20, 0.01
    floor = b_true * np.sqrt(2.0 * np.log(2.0) / np.pi)
    k_rrw = floor / np.sqrt(1000.0 / 3.0)
    y = (
        _flicker(rng, n, fs, b_true**2 / np.pi)
        + rng.normal(0, 0.02, n)
        + np.cumsum(rng.normal(0, k_rrw / np.sqrt(fs), n))
    )
    r = allan_deviation(channel="acc_x", values=y, rate_hz=fs, gyro=False)
    on_floor = (r.taus >= 2.0) & (r.taus <= 50.0)
    np.testing.assert_allclose(r.adev[on_floor], floor, rtol=0.06)  # the floor is there
    assert not r.bias_instability_bound
    assert r.bias_instability == pytest.approx(b_true, rel=0.05)
    assert 2.0 <= r.bias_instability_tau <= 200.0


def test_certificate_noise_numbers_follow_the_sample_noise(
    doc: bytes, base: dict[str, Any]
) -> None:
    # demo gyro noise: 5e-3 V per sample at 100 Hz; S_f from the per-axis fit
    sf = base["axis_coefficients"].filter(
        (pl.col("sensor") == "gyr") & (pl.col("parameter") == "S_f_z")
    )["value"][0]
    expect = 5e-3 / sf / np.sqrt(100.0) * 60.0
    r = row(table(doc, "Noise coefficients per axis"), "gyr_z")
    assert float(r[1].split()[0]) == pytest.approx(expect, rel=0.08)


# ------------------------------------------------------------------ params and stages


def test_params_validation() -> None:
    with pytest.raises(ConfigError, match="unknown limit 'max_bias'"):
        ReportParams(limits={"max_bias": 1.0})
    with pytest.raises(ConfigError, match="limits.max_abs_bias_acc: -1"):
        Limits(max_abs_bias_acc=-1)
    with pytest.raises(ConfigError, match="allan_min_samples"):
        ReportParams(allan_min_samples=3)
    assert ReportParams(limits={"max_abs_bias_gyr": None}).limits.max_abs_bias_gyr is None


def test_unit_stage_renders_the_certificate(base: dict[str, pl.DataFrame], doc: bytes) -> None:
    spec = get_stage("report.unit")
    assert spec.scope == "unit" and spec.outputs == {"html": Blob(".html")}
    assert {"sessions", "segments", "samples"} == set(spec.inputs)
    assert {"axis_coefficients", "thermal", "failures", "truth"} <= set(spec.optional_inputs)
    out = spec.func(StageContext(unit=UNIT, inputs=base, units=(UNIT,)), ReportParams())
    assert out == {"html": doc}


def test_fmt_tenths_matches_rounded_formatting() -> None:
    v = np.random.default_rng(0).normal(0, 300, 3000)
    expect = [f"{x:.1f}" for x in np.rint(v * 10) / 10]
    expect = ["0.0" if e == "-0.0" else e for e in expect]
    assert fmt_tenths(v) == expect
    assert fmt_tenths(v[:10]) == expect[:10]  # the small-array path agrees


@pytest.mark.parametrize(
    ("lo", "hi"), [(0.0, 1.0), (0.4712, 0.5303), (-150.0, 150.0), (1e-6, 3e-6)]
)
def test_nice_ticks_cover_the_range_with_round_steps(lo: float, hi: float) -> None:
    ticks, step = nice_ticks(lo, hi)
    assert 2 <= len(ticks) <= 11
    mant = step / 10 ** np.floor(np.log10(step))
    assert min(abs(mant - m) for m in (1, 2, 2.5, 5, 10)) < 1e-9
    assert lo - 1e-12 <= ticks[0] <= lo + step and hi - step <= ticks[-1] <= hi + 1e-12


def test_svg_figures_are_well_formed_and_inside_their_viewbox() -> None:
    x = np.linspace(0, 10, 500)
    svg = xy_plot(
        series=[Series(x, np.sin(x), label="a&b"), Series(x, np.cos(x), style="points")],
        title="t<1>",
        xlabel="x",
        ylabel="y",
    )
    root = ET.fromstring(str(svg))
    assert root.tag.endswith("svg")
    w, h = (float(v) for v in root.attrib["viewBox"].split()[2:])
    lines = [el for el in root.iter() if el.tag.endswith("polyline")]
    assert all(el.attrib["transform"] == "scale(0.1)" for el in lines)  # integer tenths of a px
    xy = np.array([int(c) for el in lines for c in el.attrib["points"].split()]).reshape(-1, 2) / 10
    assert len(xy) == 500 and (xy[:, 0] >= 0).all() and (xy[:, 0] <= w).all()
    assert (xy[:, 1] >= 0).all() and (xy[:, 1] <= h).all()
    texts = [el.text for el in root.iter() if el.tag.endswith("text")]
    assert "t<1>" in texts and "a&b" in texts  # escaped in the markup, intact once parsed
    hist = strip_histogram(
        values=np.arange(50.0),
        flagged=np.arange(50) == 3,
        labels=[f"u{i}" for i in range(50)],
        title="h",
    )
    root = ET.fromstring(str(hist))
    circles = [el for el in root.iter() if el.tag.endswith("circle")]
    assert len(circles) == 1 and circles[0][0].text == "u3"


def test_schemas_of_the_demo_inputs_follow_the_contracts(base: dict[str, pl.DataFrame]) -> None:
    from strapcal.schemas import check_frame

    check_frame(base["sessions"], SESSIONS, name="sessions")
    check_frame(base["segments"], SEGMENTS, name="segments")
    check_frame(base["acc_coefficients"], COEFFICIENTS, name="coefficients")


def test_thermal_status_gives_the_reason_of_a_missing_model(base: dict[str, pl.DataFrame]) -> None:
    status = pl.DataFrame(
        {
            "unit": [UNIT],
            "status": ["no_model"],
            "reason": ["acc triad_lm b_x: 1 temperature (25 C); a model needs 2 or more"],
            "n_temperatures": [1],
        }
    )
    text = render({**base, "thermal_status": status}).decode()
    assert (
        "No temperature model: acc triad_lm b_x: 1 temperature (25 C); a model needs 2 or more"
        in text
    )


def test_residual_kinds_are_summarised_separately(base: dict[str, pl.DataFrame]) -> None:
    gyr = base["gyr_residuals"].filter(pl.col("method") == "triad_lm")
    norm = gyr.with_columns(pl.lit("norm").alias("residual_kind"))
    vector = gyr.with_columns(pl.lit("vector").alias("residual_kind"), pl.col("after") * 3.0)
    res = pl.concat([norm, vector]).with_columns(pl.col("segment_id").cast(pl.Int32))
    out = render({**base, "gyr_residuals": res})
    rows = table(out, "RMS of the triad residuals")
    got = {r[3]: float(r[6]) for r in rows[1:] if r[1] == "gyr"}
    rms = float(np.sqrt(np.mean(gyr["after"].to_numpy() ** 2)))
    assert got["norm"] == pytest.approx(rms, rel=1e-3)
    assert got["vector"] == pytest.approx(3.0 * rms, rel=1e-3)
    checks = table(out, "Checks")
    assert {r[3] for r in checks if r[0] == "gyr" and r[3].startswith("rms_after")} == {
        "rms_after_norm",
        "rms_after_vector",
    }
