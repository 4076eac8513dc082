"""Sensor models: files, validation, resolution, SESSIONS rows, and the import of raw counts."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import yaml

from strapcal import protocols
from strapcal.datasets import SESSION_FILE, parse_session_yaml
from strapcal.errors import ConfigError, InputError
from strapcal.ingest import load_session, parse_imu_tk, read_csv, read_imucal
from strapcal.ingest.session import SENSOR_MODEL_FILE
from strapcal.models import G0
from strapcal.pipeline.registry import StageContext, get_stage
from strapcal.schemas import SESSIONS
from strapcal.sensors import (
    SENSOR_MODELS,
    NominalConversion,
    dump_sensor_model,
    get_sensor_model,
    load_sensor_model,
    nominal_conversion,
    parse_sensor_model,
    resolve_sensor_model,
    session_sensor_model,
)
from strapcal.sim import draw_unit, get_preset, simulate_session
from strapcal.stages.ingest import IngestParams
from test_ingest_cli import _invoke, _sources
from test_ingest_readers import ANNOTATED, FERRARIS_CSV, _need, known_frame

#: The module docstring's example, as a user would write it.
EXAMPLE = """\
schema: 1
name: acme-imu16
description: ACME IMU, unsigned 16-bit counts
acc:
  raw_unit: counts
  offset: 32768
  scale: [414.2, 413.1, 415.0]
  scale_per: m/s^2
  rails: {bits: 16, signed: false}
  range_g: 8
gyr:
  raw_unit: counts
  offset: [32700, 32768, 32800]
  scale: 4777
  scale_per: rad/s
  rails: {low: 0, high: 65535}
  range_dps: 390
temp_range_c: [-40, 85]
"""


def _write(tmp_path: Path, text: str = EXAMPLE, name: str = "acme.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


# ---------------------------------------------------------------------------------- the file
def test_example_file_gives_per_axis_conversions(tmp_path: Path) -> None:
    model = load_sensor_model(_write(tmp_path))
    assert model.name == "acme-imu16" and model.acc_range_g == 8.0
    assert model.temp_range_c == (-40.0, 85.0)
    # counts per m/s^2 -> per g; counts per rad/s -> per deg/s
    assert model.acc.scales == pytest.approx((414.2 * G0, 413.1 * G0, 415.0 * G0), rel=1e-15)
    assert model.gyr.scales == pytest.approx((4777 * math.pi / 180,) * 3, rel=1e-15)
    assert model.acc.offsets == (32768.0,) * 3 and model.gyr.offsets == (32700.0, 32768.0, 32800.0)
    assert (model.acc.rail_low, model.acc.rail_high) == (0.0, 65535.0) == model.gyr.rails
    # the scalar view is the mean over the axes; the per-axis values are what converts
    assert model.gyr.offset == pytest.approx((32700 + 32768 + 32800) / 3)
    acc = nominal_conversion(model, "acc")
    assert acc.source == "nominal acme-imu16" and acc.raw_unit == "counts"
    # 1 g on each axis, in counts, reads G0 m/s^2 per axis (Eq. 10)
    one_g = np.array(model.acc.offsets) + np.array(model.acc.scales)
    np.testing.assert_allclose(acc.to_physical(one_g), [G0] * 3, rtol=1e-12)
    # 1 rad/s on each gyro axis reads 180/pi deg/s (Eq. 17)
    raw = np.array(model.gyr.offsets) + 4777.0
    np.testing.assert_allclose(
        nominal_conversion(model, "gyr").to_physical(raw), [180 / math.pi] * 3
    )


def test_shipped_models_keep_scalar_values_and_rails() -> None:
    mpu = get_sensor_model("mpu6050")
    assert (mpu.acc.offset, mpu.acc.scale, mpu.gyr.scale) == (0.0, 16384.0, 131.0)
    assert (mpu.acc.rail_low, mpu.acc.rail_high) == (-32768.0, 32767.0)
    assert mpu.acc.to_physical(16384.0) == 1.0 and not mpu.acc.per_axis
    u16 = get_sensor_model("consumer_u16")
    assert u16.acc.rails == (0.0, 65535.0) and u16.acc.offset == 32768.0
    assert u16.acc.scale / G0 == pytest.approx(414.0, rel=1e-12)
    assert u16.gyr.scale * 180 / math.pi == pytest.approx(4777.0, rel=1e-12)
    for name in ("si", "si_rad"):  # SI models have no rails
        si = get_sensor_model(name)
        assert si.acc.rails is None and si.gyr.rails is None
        assert math.isinf(si.acc.rail_low) and math.isinf(si.gyr.rail_high)
    conv = NominalConversion.of("counts", [1.0, 2.0, 3.0], 10.0)
    assert conv.per_axis and conv.offset == 2.0 and conv.offsets == (1.0, 2.0, 3.0)


def test_dump_reads_back_equal_for_shipped_and_file_models(tmp_path: Path) -> None:
    for model in (*SENSOR_MODELS.values(), load_sensor_model(_write(tmp_path))):
        text = dump_sensor_model(model)
        row = {"unit": "u", "session": "s", "sensor_model": model.name, "sensor_model_yaml": text}
        assert session_sensor_model(row) == model
    back = parse_sensor_model(dump_sensor_model(load_sensor_model(_write(tmp_path))), source="x")
    assert back.acc.scales == load_sensor_model(_write(tmp_path)).acc.scales


@pytest.mark.parametrize(
    ("change", "fragment"),
    [
        (("name: acme-imu16\n", ""), "missing field 'name'"),
        (("  range_dps: 390\n", ""), "missing field 'gyr.range_dps'"),
        (("  scale_per: m/s^2", "  scale_pr: m/s^2"), "unknown field 'acc.scale_pr' (did you mean 'scale_per'?)"),
        (("temp_range_c:", "temp_rang_c:"), "unknown field 'temp_rang_c' (did you mean 'temp_range_c'?)"),
        (("  offset: 32768", "  offset: high"), "field 'acc.offset' must be a finite number"),
        (("  scale: 4777", "  scale: -4777"), "field 'gyr.scale' must be positive"),
        (("  scale: 4777", "  scale: 0"), "field 'gyr.scale' must be positive"),
        (("scale: [414.2, 413.1, 415.0]", "scale: [414.2, 413.1]"), "field 'acc.scale' must be a number or a list of three"),
        (("  range_g: 8", "  range_g: yes"), "field 'acc.range_g' must be a number"),
        (("raw_unit: counts\n  offset: 32768", "raw_unit: count\n  offset: 32768"), "field 'acc.raw_unit' is 'count' (did you mean 'counts'?)"),
        (("{low: 0, high: 65535}", "{low: 65535, high: 0}"), "field 'gyr.rails.low' must be below 'high'"),
        (("{low: 0, high: 65535}", "{low: 0, high: 32767}"), "field 'gyr.offset' (y=32768, z=32800) is not inside"),
        (("{bits: 16, signed: false}", "{bits: 16, signed: true}"), "field 'acc.offset' (x=32768, y=32768, z=32768) is not inside the 16-bit signed rails"),
        (("{bits: 16, signed: false}", "{bits: 16}"), "missing field 'acc.rails.signed'"),
        (("name: acme-imu16", "name: mpu6050"), "field 'name' 'mpu6050' is reserved"),
        (("name: acme-imu16", "name: my imu"), "field 'name' 'my imu' must be one word"),
        (("temp_range_c: [-40, 85]", "temp_range_c: [85, -40]"), "field 'temp_range_c' must have low < high"),
        (("schema: 1", "schema: 2"), "field 'schema' is 2"),
    ],
)  # fmt: skip
def test_bad_files_name_the_file_and_field(
    tmp_path: Path, change: tuple[str, str], fragment: str
) -> None:
    text = EXAMPLE.replace(*change)
    assert text != EXAMPLE
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_sensor_model(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}: ") and fragment in msg and "\n" not in msg


def test_resolve_names_files_and_none(tmp_path: Path) -> None:
    assert resolve_sensor_model("mpu6050") is SENSOR_MODELS["mpu6050"]
    _write(tmp_path, name="m.yml")
    assert resolve_sensor_model("m.yml", base=tmp_path).name == "acme-imu16"
    with pytest.raises(ConfigError, match="did you mean mpu6050"):
        resolve_sensor_model("mpu6500")
    with pytest.raises(ConfigError, match="'none' declares no model"):
        resolve_sensor_model("none")
    with pytest.raises(ConfigError, match="no such sensor-model file"):
        resolve_sensor_model("missing.yaml", base=tmp_path)
    # rows without a document: shipped names resolve, 'none' and free labels are no model
    assert session_sensor_model({"sensor_model": "si"}) is SENSOR_MODELS["si"]
    assert session_sensor_model({"sensor_model": "none", "sensor_model_yaml": None}) is None
    assert session_sensor_model({"sensor_model": "my_board"}) is None


def test_session_yaml_refuses_model_paths_outside_the_project() -> None:
    text = (
        "unit: u\nsession: s\ndate: '2026-01-02'\nsensor_model: ../models/x.yaml\n"
        "raw_units: {acc: counts, gyr: counts}\nsample_rate_hz: 100\nprotocol: none\n"
    )
    with pytest.raises(ConfigError, match="field 'sensor_model': sensor-model file"):
        parse_session_yaml(text, source="s.yaml")
    ok = parse_session_yaml(text.replace("../models/x.yaml", "sensors/x.yaml"), source="s.yaml")
    assert ok.sensor_model == "sensors/x.yaml"


# ------------------------------------------------------------------- simulated unsigned counts
def _u16_recording(tmp_path: Path, *, clip_rows: int = 0) -> tuple[Path, Path]:
    """An unsigned16 unit's eighteen-position session as two imu_tk files (t, x, y, z)."""
    truth = draw_unit(get_preset("unsigned16"), unit="u16-1", seed=11)
    sim = simulate_session(truth, protocols.get("eighteen_position"), session="s", seed=2)
    s = sim.samples
    acc = s.select("acc_x", "acc_y", "acc_z").to_numpy()
    if clip_rows:
        acc[:clip_rows, 0] = 65535.0
    gyr = s.select("gyr_x", "gyr_y", "gyr_z").to_numpy()
    t = s["t"].to_numpy()
    paths = []
    for name, v in (("acc.txt", acc), ("gyr.txt", gyr)):
        path = tmp_path / name
        path.write_text(
            "\n".join(
                f"{ti:.6f} {x:.0f} {y:.0f} {z:.0f}" for ti, (x, y, z) in zip(t, v, strict=True)
            )
        )
        paths.append(path)
    return paths[0], paths[1]


def _import_u16(tmp_path: Path, *extra: object) -> tuple[int, str]:
    acc, gyr = _u16_recording(tmp_path)
    code, _, err = _invoke(
        "import", acc, "--format", "imu_tk", "--gyro-file", gyr, "--unit", "u16",
        "--session", "s1", "--sample-rate", "100", "--project", tmp_path / "p", *extra,
    )  # fmt: skip
    return code, err


def _ingest(project: Path, unit: str = "u16") -> dict[str, pl.DataFrame]:
    ctx = StageContext(unit=unit, inputs={}, sources=_sources(project, unit), units=(unit,))
    return get_stage("ingest.datasets").func(ctx, IngestParams())  # type: ignore[return-value]


def test_unsigned_counts_with_no_model_record_none_and_no_rails(tmp_path: Path) -> None:
    code, err = _import_u16(tmp_path)
    assert code == 0, err
    assert "at the rails" not in err  # unsigned data near 32768 are not "saturated" int16
    assert "counts with no sensor model" in err and "--sensor-model" in err
    folder = tmp_path / "p" / "datasets" / "u16" / "s1"
    meta = parse_session_yaml((folder / SESSION_FILE).read_bytes(), source="s")
    assert meta.sensor_model == "none" and meta.raw_units["acc"] == "counts"
    row = _ingest(tmp_path / "p")["sessions"].row(0, named=True)
    assert row["sensor_model"] == "none" and row["sensor_model_yaml"] is None
    assert session_sensor_model(row) is None


def test_import_with_model_file_copies_it_into_the_session(tmp_path: Path) -> None:
    text = EXAMPLE.replace("offset: [32700, 32768, 32800]", "offset: 32768")
    model_path = _write(tmp_path, text)
    code, err = _import_u16(tmp_path, "--sensor-model", model_path)
    assert code == 0, err
    assert "no sensor model" not in err and "at the rails" not in err
    folder = tmp_path / "p" / "datasets" / "u16" / "s1"
    assert (folder / SENSOR_MODEL_FILE).read_bytes() == model_path.read_bytes()
    meta = parse_session_yaml((folder / SESSION_FILE).read_bytes(), source="s")
    assert meta.sensor_model == SENSOR_MODEL_FILE and SENSOR_MODEL_FILE in meta.content_hashes
    out = _ingest(tmp_path / "p")
    row = out["sessions"].row(0, named=True)
    assert out["sessions"].columns == list(SESSIONS)
    assert row["sensor_model"] == "acme-imu16"
    assert session_sensor_model(row) == load_sensor_model(model_path)
    # the model's content is part of the session: editing the copy is caught on ingest
    (folder / SENSOR_MODEL_FILE).write_text(text.replace("range_g: 8", "range_g: 4"))
    with pytest.raises(InputError, match="sensor_model.yaml: content changed"):
        _ingest(tmp_path / "p")


def test_import_with_shipped_model_warns_only_at_its_rails(tmp_path: Path) -> None:
    acc, gyr = _u16_recording(tmp_path, clip_rows=7)
    code, _, err = _invoke(
        "import", acc, "--format", "imu_tk", "--gyro-file", gyr, "--unit", "u16",
        "--session", "s1", "--sample-rate", "100", "--project", tmp_path / "p",
        "--sensor-model", "consumer_u16",
    )  # fmt: skip
    assert code == 0, err
    assert "samples at the rails (saturated) per channel: acc_x: 7\n" in err
    row = _ingest(tmp_path / "p")["sessions"].row(0, named=True)
    assert row["sensor_model"] == "consumer_u16"
    assert session_sensor_model(row) is SENSOR_MODELS["consumer_u16"]


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["--sensor-model", "mpu6500"], "--sensor-model: unknown sensor model 'mpu6500' (did you mean mpu6050"),
        (["--sensor-model", "nope.yaml"], "--sensor-model nope.yaml: no such file"),
        (["--bits", "16"], "--bits needs --signed or --unsigned"),
        (["--unsigned"], "--signed/--unsigned go with --bits"),
        (["--sensor-model", "si", "--acc-unit", "counts", "--gyr-unit", "counts"], "raw_units.acc 'counts' does not match sensor model 'si'"),
        (["--sensor-model", "si"], "acc declared in m/s^2 but the values are integers"),
        (["--acc-unit", "m/s^2", "--gyr-unit", "deg/s"], "acc declared in m/s^2 but the values are integers"),
    ],
)  # fmt: skip
def test_import_refusals(tmp_path: Path, args: list[str], fragment: str) -> None:
    code, err = _import_u16(tmp_path, *args)
    assert code == 2 and err.startswith("error: ") and fragment in err and err.count("\n") == 1
    assert not (tmp_path / "p" / "datasets").exists()


def test_bits_declare_rails_for_counts(tmp_path: Path) -> None:
    acc, gyr = _u16_recording(tmp_path, clip_rows=3)
    res = parse_imu_tk(acc.read_bytes(), gyr.read_bytes(), acc_source="a", gyr_source="g")
    assert not any("rails" in w for w in res.warnings)
    from strapcal.ingest import model_options

    opts = model_options(None, raw_units={"acc": "counts", "gyr": "counts"}, bits=16, signed=False)
    res = parse_imu_tk(acc.read_bytes(), gyr.read_bytes(), acc_source="a", gyr_source="g", **opts)  # type: ignore[arg-type]
    assert "samples at the rails (saturated) per channel: acc_x: 3" in res.warnings[-1]


def test_session_model_file_from_the_project(tmp_path: Path) -> None:
    code, err = _import_u16(tmp_path)
    assert code == 0, err
    project = tmp_path / "p"
    files = _sources(project, "u16")
    session_files = {k.split("/", 1)[1]: v for k, v in files.items() if k.startswith("s1/")}
    doc = yaml.safe_load(session_files[SESSION_FILE])
    doc["sensor_model"] = "sensors/acme.yaml"
    doc["content_hashes"].pop(SESSION_FILE, None)
    session_files[SESSION_FILE] = yaml.safe_dump(doc).encode()
    with pytest.raises(ConfigError, match="'sensors/acme.yaml' is neither in the session folder"):
        load_session(session_files, unit="u16", session="s1")
    project_files = {"sensors/acme.yaml": EXAMPLE.encode()}
    _, row = load_session(session_files, unit="u16", session="s1", project_files=project_files)
    assert row["sensor_model"] == "acme-imu16"
    assert session_sensor_model(row) == parse_sensor_model(EXAMPLE, source="x")
    wrong = {"sensors/acme.yaml": EXAMPLE.replace("raw_unit: counts", "raw_unit: V").encode()}
    with pytest.raises(ConfigError, match="raw_units.acc 'counts' does not match sensor model"):
        load_session(session_files, unit="u16", session="s1", project_files=wrong)


# ------------------------------------------------------------------------------- counts vs SI
def test_real_si_csv_declared_counts_is_refused() -> None:
    with pytest.raises(InputError) as err:
        read_imucal(_need(FERRARIS_CSV), sample_rate_hz=102.4, acc_unit="counts", gyr_unit="counts")
    msg = str(err.value)
    assert "acc declared in counts but 100 % of the values are not integers" in msg
    assert "looks like m/s^2, not counts" in msg and "\n" not in msg
    ok = read_imucal(FERRARIS_CSV, sample_rate_hz=102.4, check_rate=False)  # declared SI: fine
    assert ok.raw_units["acc"] == "m/s^2"


def test_real_counts_csv_declared_si_is_refused() -> None:
    with pytest.raises(InputError) as err:
        read_imucal(
            _need(ANNOTATED),
            sample_rate_hz=204.8,
            acc_unit="m/s^2",
            gyr_unit="deg/s",
            check_rate=False,
        )
    msg = str(err.value)
    assert "acc declared in m/s^2 but the values are integers" in msg
    assert "look like raw counts" in msg and "--acc-unit counts" in msg
    assert read_imucal(ANNOTATED, sample_rate_hz=204.8).raw_units["acc"] == "counts"


def test_unsigned_gyro_counts_declared_deg_s_are_refused(tmp_path: Path) -> None:
    frame = known_frame()
    gyr = {c: (frame[c] * 83.4 + 32768).round() for c in ("gyr_x", "gyr_y", "gyr_z")}
    path = tmp_path / "rec.csv"
    frame.with_columns(**gyr).write_csv(path)
    with pytest.raises(
        InputError,
        match="gyr declared in deg/s but the values are integers with a median magnitude of 56758",
    ):
        read_csv(path, sample_rate_hz=100.0)  # fmt: skip


def test_imu_tk_timestamps_that_differ_name_both_files() -> None:
    rows = "\n".join(f"{i / 100:.2f} 0 0 16384" for i in range(300)).encode()
    shifted = "\n".join(f"{i / 100 + 0.004:.3f} 0 0 0" for i in range(300)).encode()
    with pytest.raises(InputError) as err:
        parse_imu_tk(rows, shifted, acc_source="acc.txt", gyr_source="gyr.txt")
    msg = str(err.value)
    assert msg.startswith("acc.txt and gyr.txt: the accelerometer and gyro timestamps differ")
    assert "first at sample 0: t=0 vs 0.004 s" in msg and "\n" not in msg


# ----------------------------------------------------------------------- the unsigned16 preset
def test_unsigned16_writes_integer_counts_around_32768() -> None:
    truth = draw_unit(get_preset("unsigned16"), unit="sim-0001", seed=4)
    assert truth.sensor_model == "consumer_u16" and truth.acc_raw_unit == "counts"
    assert truth.acc_rails == (0.0, 65535.0) == truth.gyr_rails
    for name in ("eighteen_position", "eighteen_rate"):
        sim = simulate_session(truth, protocols.get(name), session=name, seed=1)
        raw = sim.samples.select("acc_x", "acc_y", "acc_z", "gyr_x", "gyr_y", "gyr_z").to_numpy()
        assert np.all(raw == np.round(raw)) and raw.min() >= 0 and raw.max() <= 65535
        assert np.all(np.abs(np.median(raw, axis=0) - 32768) < 1500)
        # 1 g is about 4060 counts: the static poses span about 32768 +- 4060
        assert raw[:, :3].max() - raw[:, :3].min() == pytest.approx(2 * 414 * G0, rel=0.05)
        assert sim.meta.sensor_model == "consumer_u16" and sim.meta.sample_rate_hz == 100.0


def test_unsigned16_draws_follow_the_preset() -> None:
    preset = get_preset("unsigned16")
    units = [draw_unit(preset, unit=f"sim-{i:04d}", seed=9) for i in range(400)]
    braw = np.array([u.acc_braw for u in units] + [u.gyr_braw for u in units])
    assert np.abs(braw.mean(axis=0) - 32768).max() < 3 * 200 / math.sqrt(800) * 2
    assert braw.std(axis=0) == pytest.approx([200.0] * 3, rel=0.1)
    acc_sf = np.array([u.acc_sf for u in units])
    assert acc_sf.mean(axis=0) / G0 == pytest.approx([414.0] * 3, rel=2e-3)
    gyr_sf = np.array([u.gyr_sf for u in units])
    assert gyr_sf.mean(axis=0) * 180 / math.pi == pytest.approx([4777.0] * 3, rel=2e-3)
    # accelerometer misalignments between 1 and 3 deg
    acc_deg = np.degrees(np.array([u.acc_params[:3] for u in units]))
    assert np.all((np.abs(acc_deg) > 1.0) & (np.abs(acc_deg) < 3.0))
    # the gyro triad is the accelerometer's rotated by (2, -3, 2.5) deg: M_g - M_a is skew
    from strapcal.models import acc_matrix, gyr_matrix

    rot = []
    for u in units:
        d = gyr_matrix(*u.gyr_params[:6]) - acc_matrix(*u.acc_params[:3])
        rot.append([d[2, 1], d[0, 2], d[1, 0]])
    np.testing.assert_allclose(np.degrees(np.mean(rot, axis=0)), [2.0, -3.0, 2.5], atol=0.05)
