"""``strapcal calibrate`` end to end on synthetic recordings with known coefficients."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from typer.testing import CliRunner

from strapcal.cli import app
from strapcal.models import ACC_PARAMS, G0, GYR_PARAMS, acc_inverse, gyr_inverse
from strapcal.protocols.loader import get as get_protocol

RATE_HZ = 100.0
P_ACC = np.array([0.01, -0.02, 0.015, 0.04, -0.03, 0.05, 0.01, -0.005, 0.02, 1e-3, -2e-3, 5e-4])
Q_GYR = np.array([0.01, 0.02, -0.01, -0.02, 0.005, 0.015, 0.5, -0.8, 1.2, 0.01, -0.02, 0.03])


def _slerp(a: np.ndarray, b: np.ndarray, s: np.ndarray) -> np.ndarray:
    omega = np.arccos(np.clip(a @ b, -1.0, 1.0))
    if omega < 1e-9:
        return np.tile(a, (len(s), 1))
    if abs(omega - np.pi) < 1e-6:  # opposite poses: go through a perpendicular direction
        mid = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        mid /= np.linalg.norm(mid)
        half = len(s) // 2
        return np.vstack([_slerp(a, mid, s[:half] * 2), _slerp(mid, b, s[half:] * 2 - 1)])
    return (np.sin((1 - s) * omega)[:, None] * a + np.sin(s * omega)[:, None] * b) / np.sin(omega)


def _recording(dirs, *, rates=None, seed=0, saturate=False):
    """Static (or spinning) poses joined by 1 s slews; returns an SI samples frame."""
    rng = np.random.default_rng(seed)
    f_p, w_p = [], []
    hold = int(2.0 * RATE_HZ)
    slew = int(1.0 * RATE_HZ)
    for k, d in enumerate(dirs):
        d = np.asarray(d, float) / np.linalg.norm(d)
        if rates is not None:
            f_p.append(np.tile(G0 * d, (hold // 2, 1)))  # still before spinning
            w_p.append(np.zeros((hold // 2, 3)))
            ramp = np.linspace(0, 1, slew // 2)[:, None]
            for block in (ramp, np.ones((int(3.0 * RATE_HZ), 1)), ramp[::-1]):
                f_p.append(np.tile(G0 * d, (len(block), 1)))
                w_p.append(block * rates * d)
        else:
            f_p.append(np.tile(G0 * d, (hold, 1)))
            w_p.append(np.zeros((hold, 3)))
        nxt = np.asarray(dirs[(k + 1) % len(dirs)], float)
        nxt /= np.linalg.norm(nxt)
        s = 0.5 - 0.5 * np.cos(np.linspace(0, np.pi, slew))
        path = _slerp(d, nxt, s)
        f_p.append(G0 * path)
        w_p.append(np.tile(40.0 * np.cross(d, nxt + 0.3), (slew, 1)))
    fp, wp = np.vstack(f_p), np.vstack(w_p)
    acc = acc_inverse(P_ACC, fp) + rng.normal(0, 0.01, fp.shape)
    gyr = gyr_inverse(Q_GYR, wp) + rng.normal(0, 0.05, wp.shape)
    if saturate:
        acc = np.clip(acc, -2.0, 2.0)
    n = len(acc)
    return pl.DataFrame(
        {
            "t": np.arange(n) / RATE_HZ,
            **{f"acc_{a}": acc[:, i] for i, a in enumerate("xyz")},
            **{f"gyr_{a}": gyr[:, i] for i, a in enumerate("xyz")},
            "temp_c": np.full(n, 25.0),
        }
    )


def _dirs(name: str) -> list:
    return [s.gravity for s in get_protocol(name).steps]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("rec")
    acc = root / "eighteen.csv"
    _recording(_dirs("eighteen_position"), seed=1).write_csv(acc)
    gyr = root / "rate.parquet"
    _recording(_dirs("eighteen_rate"), rates=100.0, seed=2).write_parquet(gyr)
    return acc, gyr


def _run(*args):
    """Invoke ``strapcal calibrate`` with ``args``."""
    return CliRunner().invoke(app, ["calibrate", *map(str, args)])


def test_calibrate_json_recovers_truth(files):
    acc, gyr = files
    res = _run(acc, "--protocol", "eighteen_position", "--rate-file", gyr, "--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert set(doc) == {
        "method", "coefficients", "segments", "residuals", "conversions", "gyro", "sample_rate_hz"
    }  # fmt: skip
    coeffs = {(c["sensor"], c["method"], c["parameter"]): c for c in doc["coefficients"]}
    for i, p in enumerate(ACC_PARAMS):
        c = coeffs[("acc", "triad_lm", p)]
        assert c["observable"] and abs(c["value"] - P_ACC[i]) < 5 * c["se"] + 1e-6, (p, c)
    for i, p in enumerate(GYR_PARAMS):
        c = coeffs[("gyr", "triad_lm", p)]
        assert c["observable"], p  # vector residual: spin axis along gravity
        assert abs(c["value"] - Q_GYR[i]) < 5 * c["se"] + 2e-3, (p, c)
    static = [s for s in doc["segments"] if s["kind"] == "static" and s["rejected"] is None]
    assert len(static) >= 18
    cal = np.array([s["calibrated_mean"] for s in static])
    np.testing.assert_allclose(np.linalg.norm(cal, axis=1), G0, atol=0.01)
    assert (
        doc["residuals"]["acc"]["triad_lm"]["rms_after"]
        < doc["residuals"]["acc"]["triad_lm"]["rms_before"]
    )


def test_calibrate_simulated_paper_unit_in_raw_units(tmp_path):
    """Duty cycle and volts from the full simulator, 1 s poses as the protocol prescribes."""
    from strapcal.sensors import get_sensor_model
    from strapcal.sim import SimOptions, draw_unit, equivalent_triad, get_preset, simulate_session

    unit = draw_unit(get_preset("paper"), unit="cli-unit", seed=3)
    opts = SimOptions(thermal=False)
    sess = simulate_session(
        unit, get_protocol("eighteen_position"), session="a", seed=3, options=opts
    )
    path = tmp_path / "paper.parquet"
    sess.samples.drop("step").write_parquet(path)
    res = _run(
        path, "--protocol", "eighteen_position", "--sensor-model", "adxl202_adxrs150", "--json"
    )
    assert res.exit_code == 0, res.stderr
    model = get_sensor_model("adxl202_adxrs150")
    p_true, _ = equivalent_triad(
        unit,
        acc_sf=(model.acc.scale,) * 3,
        acc_braw=(model.acc.offset,) * 3,
        gyr_sf=(model.gyr.scale,) * 3,
        gyr_braw=(model.gyr.offset,) * 3,
    )
    doc = json.loads(res.stdout)
    got = {c["parameter"]: c for c in doc["coefficients"] if c["method"] == "triad_lm"}
    for i, p in enumerate(ACC_PARAMS):
        assert abs(got[p]["value"] - p_true[i]) < 4.5 * got[p]["se"], (p, got[p], p_true[i])


def test_calibrate_table_output(files):
    acc, _ = files
    res = _run(acc, "--protocol", "eighteen_position")
    assert res.exit_code == 0, res.output
    assert "theta_yz" in res.stdout and "paper_one_step" in res.stdout


def test_calibrate_errors_are_one_line(tmp_path):
    few = tmp_path / "few.csv"
    _recording(_dirs("eighteen_position")[:4], seed=3).write_csv(few)
    res = _run(few, "--protocol", "eighteen_position", "--json")
    assert (
        res.exit_code != 0
        and "distinct" in res.stderr
        and len(res.stderr.strip().splitlines()) == 1
    )
    # eight poses in the horizontal plane of the unit: coplanar, with a protocol that commands them
    plane = [[float(np.cos(a)), float(np.sin(a)), 0.0] for a in np.linspace(0, 2 * np.pi, 8, False)]
    flat_protocol = tmp_path / "flat.yaml"
    steps = "".join(
        f"  - {{kind: static, duration_s: 2, gravity: [{v[0]:.12f}, {v[1]:.12f}, 0.0]}}\n"
        for v in plane
    )
    flat_protocol.write_text(
        f"name: flat\nversion: 1\ndescription: coplanar poses\nsensor: acc\nsteps:\n{steps}"
    )
    flat = tmp_path / "flat.csv"
    _recording(plane, seed=4).write_csv(flat)
    res = _run(flat, "--protocol", flat_protocol, "--json")
    assert res.exit_code != 0 and "coplanar" in res.stderr, res.stderr
    # a converter whose rails (+-10000 counts, 0.61 g) every pose drives an axis into
    sat = tmp_path / "sat.csv"
    counts = _recording(_dirs("eighteen_position"), seed=5).with_columns(
        [(pl.col(f"acc_{a}") / G0 * 16384).clip(-10000, 10000).round() for a in "xyz"]
        + [(pl.col(f"gyr_{a}") * 131).round() for a in "xyz"]
    )
    counts.write_csv(sat)
    narrow = tmp_path / "narrow.yaml"
    narrow.write_text(
        "name: narrow\n"
        "acc: {raw_unit: counts, offset: 0, scale: 16384, rails: {low: -10000, high: 10000}, range_g: 2}\n"
        "gyr: {raw_unit: counts, offset: 0, scale: 131, range_dps: 250}\n"
        "temp_range_c: [-40, 85]\n"
    )
    res = _run(sat, "--protocol", "eighteen_position", "--json", "--sensor-model", narrow)
    assert res.exit_code != 0 and "saturated" in res.stderr, res.stderr
    bad = tmp_path / "bad.csv"
    pl.DataFrame({"t": [0.0, 0.01], "acc_x": [0.0, 0.0]}).write_csv(bad)
    res = _run(bad, "--protocol", "eighteen_position", "--json")
    assert res.exit_code != 0 and "missing column" in res.stderr
    res = _run(few, "--protocol", "eighteen_position", "--raw-units", "acc=counts,gyr=deg/s")
    assert res.exit_code != 0 and "looks like m/s^2, not counts" in res.stderr, res.stderr


# --------------------------------------------------------------------------- no rate table

FERRARIS = (
    Path(__file__).resolve().parents[1].parent / "shared" / "data" / "imucal_ferraris_session"
)
FERRARIS_FS = 102.4


@pytest.fixture(scope="module")
def handheld_counts(tmp_path_factory):
    """A simulated hand-held session of a consumer MEMS unit in raw counts, and its unit."""
    from strapcal.sim import draw_unit, get_preset, simulate_session

    unit = draw_unit(get_preset("consumer_mems"), unit="imu-1", seed=5)
    sim = simulate_session(
        unit, get_protocol("handheld"), session="s1", seed=5, sample_rate_hz=100.0
    )
    path = tmp_path_factory.mktemp("hh") / "handheld.parquet"
    sim.samples.drop("step").write_parquet(path)
    return path, unit, sim.meta.sensor_model


def test_handheld_counts_match_simulator_truth(handheld_counts):
    from strapcal.sim import truth_coefficients

    path, unit, sensor_model = handheld_counts
    res = _run(path, "--protocol", "handheld", "--sensor-model", sensor_model, "--json")
    assert res.exit_code == 0, res.stderr
    doc = json.loads(res.stdout)
    assert set(doc) == {
        "method", "coefficients", "segments", "residuals", "conversions", "gyro", "sample_rate_hz"
    }  # fmt: skip
    assert {(c["sensor"], c["method"]) for c in doc["coefficients"]} == {
        ("acc", "handheld"),
        ("gyr", "handheld"),
    }
    # truth re-expressed for the nominal conversion of the preset, as the fit defines it
    truth = truth_coefficients(unit, unit="imu-1", session="s1", relative_to="nominal")
    tv = {(r["sensor"], r["parameter"]): r["value"] for r in truth.iter_rows(named=True)}
    got = {(c["sensor"], c["parameter"]): c for c in doc["coefficients"]}
    for p in GYR_PARAMS:
        c = got[("gyr", p)]
        assert c["observable"] and abs(c["value"] - tv[("gyr", p)]) < 5 * c["se"], (p, c, tv)
    for p in ACC_PARAMS:
        c = got[("acc", p)]
        if p.startswith("S_nl") and not c["observable"]:
            assert c["value"] == 0.0  # held: the poses do not drive that axis to both sides
            continue
        # the simulated unit's bias hysteresis is outside Eq. (14): allow it on the biases
        slack = abs(tv[("acc", f"{p}_hyst")]) if p.startswith("b_") else 0.0
        assert abs(c["value"] - tv[("acc", p)]) < 5 * c["se"] + slack, (p, c, tv[("acc", p)])
    gyr = doc["residuals"]["gyr"]["handheld"]
    assert gyr["converged"] and gyr["rank"] == 9 and gyr["rms_after"] < 0.5
    static = [s for s in doc["segments"] if s["kind"] == "static" and s["rejected"] is None]
    assert len(static) >= 12
    norms = np.linalg.norm([s["calibrated_mean"] for s in static], axis=1)
    np.testing.assert_allclose(norms, G0, atol=0.01)


def test_handheld_one_shot_process_loads_nothing_it_does_not_use(handheld_counts):
    """The one-shot command on a hand-held recording loads neither cvxpy, pyarrow nor the
    pipeline's stages (each costs a good part of its start-up), and gives the in-process result."""
    import subprocess
    import sys

    path, _, sensor_model = handheld_counts
    args = ["calibrate", str(path), "--protocol", "handheld", "--sensor-model", sensor_model]
    code = (
        "import json, sys\n"
        "from strapcal.cli import main\n"
        f"sys.argv = ['strapcal', *{[*args, '--json']!r}]\n"
        "try:\n    main()\nexcept SystemExit:\n    pass\n"
        "heavy = ('strapcal.stages', 'strapcal.pipeline', 'cvxpy', 'pyarrow')\n"
        "print(json.dumps([m for m in heavy if m in sys.modules]), file=sys.stderr)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(out.stderr.strip().splitlines()[-1]) == []
    got = json.loads(out.stdout)["coefficients"]
    ref = json.loads(_run(*args[1:], "--json").stdout)["coefficients"]
    assert [(c["sensor"], c["parameter"]) for c in got] == [
        (c["sensor"], c["parameter"]) for c in ref
    ]
    for a, b in zip(got, ref, strict=True):
        assert a["value"] == pytest.approx(b["value"], rel=1e-9, abs=1e-15), (a, b)


def test_handheld_errors_are_one_line(handheld_counts, tmp_path):
    path, _, sensor_model = handheld_counts
    # the first six poses only: too few for the gyro fit
    short = tmp_path / "short.parquet"
    pl.read_parquet(path).filter(pl.col("t") < 30.0).write_parquet(short)
    res = _run(short, "--protocol", "handheld", "--sensor-model", sensor_model, "--json")
    assert res.exit_code != 0 and "at least 9" in res.stderr, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    res = _run(
        path, "--protocol", "handheld", "--sensor-model", sensor_model, "--method", "ferraris"
    )
    assert res.exit_code != 0 and "--protocol ferraris" in res.stderr, res.stderr


def _ferraris_csv() -> Path:
    csv = FERRARIS / "example_ferraris_session.csv"
    if not csv.exists():
        pytest.skip(
            "Ferraris recording not found: ../shared/data/imucal_ferraris_session is only present "
            "beside a development checkout"
        )
    return csv


def test_real_ferraris_session_with_index_column():
    """The real imucal recording (n_samples index, SI units) timed by --sample-rate."""
    from strapcal.fit.ferraris import fit_ferraris

    csv = _ferraris_csv()
    res = _run(csv, "--protocol", "ferraris", "--sample-rate", FERRARIS_FS, "--json")
    assert res.exit_code == 0, res.stderr
    doc = json.loads(res.stdout)
    got = {(c["sensor"], c["parameter"]): c for c in doc["coefficients"]}
    assert {c["method"] for c in doc["coefficients"]} == {"ferraris"}
    # independent reference: the same closed form on the hand-annotated sections of the file
    raw = pl.read_csv(csv)
    sections = {
        k: (int(v["start"]), int(v["end"]))
        for k, v in json.loads(
            (FERRARIS / "example_ferraris_session_list.json").read_text()
        ).items()
    }
    ref = fit_ferraris(
        acc=raw.select([f"acc_{a}" for a in "xyz"]).to_numpy(),
        gyr=raw.select([f"gyr_{a}" for a in "xyz"]).to_numpy(),
        sections=sections,
        sample_rate_hz=FERRARIS_FS,
    )
    # detected segments are longer than the conservative annotations: agreement to a few
    # tenths of a per cent of scale, mrad of angle, hundredths of deg/s of gyro bias
    tol = {"phi": 3e-3, "theta": 3e-3, "dS": 3e-3, "b": 0.05}
    for sensor, names, vals in (
        ("acc", ACC_PARAMS[:9], ref.acc_params),
        ("gyr", GYR_PARAMS, ref.gyr_params),
    ):
        for j, p in enumerate(names):
            c = got[(sensor, p)]
            assert c["observable"], p
            assert abs(c["value"] - vals[j]) < tol[p.split("_")[0]], (sensor, p, c, vals[j])
    assert all(got[("acc", f"S_nl_{a}")]["value"] is None for a in "xyz")
    static = [s for s in doc["segments"] if s["kind"] == "static" and s["rejected"] is None]
    norms = np.linalg.norm([s["calibrated_mean"] for s in static], axis=1)
    np.testing.assert_allclose(norms, 9.81, atol=0.03)


def test_real_ferraris_wrong_sample_rate_is_named(tmp_path):
    csv = _ferraris_csv()
    timed = tmp_path / "ferraris_t.csv"
    raw = pl.read_csv(csv)
    raw.with_columns((pl.col("n_samples") / FERRARIS_FS).alias("t")).drop("n_samples").write_csv(
        timed
    )
    res = _run(timed, "--protocol", "ferraris", "--sample-rate", 2 * FERRARIS_FS, "--json")
    assert res.exit_code != 0 and len(res.stderr.strip().splitlines()) == 1
    assert "declared 204.8 Hz but timestamps give 102.4 Hz" in res.stderr, res.stderr
    res = _run(csv, "--protocol", "ferraris", "--json")
    assert res.exit_code != 0 and "--sample-rate" in res.stderr and "n_samples" in res.stderr


def test_help_summaries_keep_their_units():
    """Bracketed units are rich markup: the one-line summaries must not lose them."""
    res = CliRunner().invoke(app, ["--help"], env={"COLUMNS": "200", "NO_COLOR": "1"})
    assert res.exit_code == 0, res.output
    line = next(ln for ln in res.stdout.splitlines() if " apply " in ln)
    assert "calibrated acc in m/s^2 and gyr in deg/s" in line, line


def test_real_px4_log_reads_with_its_own_units(tmp_path):
    """A PX4 flight log is read through the import reader with the units it declares (m/s^2,
    rad/s); being a flight, not a calibration, it fails the fit with a one-line reason."""
    log = FERRARIS.parent / "px4_ulog" / "sample_log_small.ulg"
    if not log.exists():
        pytest.skip("../shared/data/px4_ulog is only present beside a development checkout")
    res = _run(log, "--protocol", "handheld", "--json")
    assert res.exit_code != 0 and len(res.stderr.strip().splitlines()) == 1, res.output
    assert "static poses, need at least 9" in res.stderr, res.stderr
    res = _run(log, "--protocol", "handheld", "--topic", "nosuch")
    assert res.exit_code != 0 and "sensor_combined" in res.stderr, res.stderr
