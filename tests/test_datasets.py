"""session.yaml parsing/validation, the datasets/ layout scan and the hash helpers."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from strapcal.datasets import (
    SessionMeta,
    dump_session_yaml,
    parse_session_yaml,
    scan_datasets,
    sha256_bytes,
    sha256_file,
    source_hash,
    validate_id,
)
from strapcal.errors import ConfigError

GOOD = """\
schema: 1
unit: imu-007
session: ferraris-01
date: "2026-12-12"
sensor_model: si
raw_units: {acc: m/s^2, gyr: deg/s}
sample_rate_hz: 102.4
protocol: ferraris
operator: ana
"""


def test_parse_good_document() -> None:
    meta = parse_session_yaml(GOOD, source="session.yaml")
    assert meta.unit == "imu-007" and meta.session == "ferraris-01"
    assert meta.sample_rate_hz == 102.4
    assert meta.raw_units == {"acc": "m/s^2", "gyr": "deg/s", "temp": "degC"}
    assert meta.operator == "ana" and meta.notes is None and meta.content_hashes == {}


def test_dump_parse_round_trip() -> None:
    meta = SessionMeta(
        unit="u1",
        session="s.2",
        date="2026-01-02T10:11:12",
        sensor_model="mpu6050",
        raw_units={"acc": "counts", "gyr": "counts", "temp": "degC"},
        sample_rate_hz=204.8,
        protocol="none",
        temperature_setpoint_c=-10.0,
        notes="chamber run",
        content_hashes={"samples.parquet": "a" * 64},
    )
    assert parse_session_yaml(dump_session_yaml(meta), source="x") == meta


def test_unquoted_yaml_date_is_accepted() -> None:
    meta = parse_session_yaml(GOOD.replace('"2026-12-12"', "2026-12-12"), source="s.yaml")
    assert meta.date == "2026-12-12"


@pytest.mark.parametrize(
    ("change", "fragment"),
    [
        (("operator: ana", "operater: ana"), "unknown field 'operater' (did you mean 'operator'?)"),
        (("unit: imu-007", "unit: ../evil"), "field 'unit'"),
        (("unit: imu-007", "unit: a/b"), "no path separators"),
        (("session: ferraris-01", "session: .hidden"), "field 'session'"),
        (("protocol: ferraris\n", ""), "missing field 'protocol'"),
        (("sample_rate_hz: 102.4", "sample_rate_hz: fast"), "field 'sample_rate_hz' must be"),
        (("sample_rate_hz: 102.4", "sample_rate_hz: -1"), "positive number"),
        (("acc: m/s^2", "acc: m/s2"), "raw_units.acc 'm/s2' is not a known unit"),
        (("gyr: deg/s", "gyr: counts"), "does not match sensor model 'si'"),
        (('date: "2026-12-12"', "date: yesterday"), "not an ISO 8601 date"),
        (("schema: 1", "schema: 9"), "field 'schema' is 9"),
        (("raw_units: {acc: m/s^2, gyr: deg/s}", "raw_units: [m/s^2]"), "field 'raw_units'"),
    ],
)
def test_bad_documents_name_file_and_field(change: tuple[str, str], fragment: str) -> None:
    text = GOOD.replace(*change)
    assert text != GOOD
    with pytest.raises(ConfigError) as err:
        parse_session_yaml(text, source="datasets/u/s/session.yaml")
    msg = str(err.value)
    assert msg.startswith("datasets/u/s/session.yaml: ")
    assert fragment in msg
    assert "\n" not in msg


def test_free_sensor_model_needs_both_units() -> None:
    text = GOOD.replace("sensor_model: si", "sensor_model: my_board").replace(
        "raw_units: {acc: m/s^2, gyr: deg/s}", "raw_units: {acc: counts}"
    )
    with pytest.raises(ConfigError, match="raw_units.gyr is missing"):
        parse_session_yaml(text, source="s.yaml")
    ok = text.replace("raw_units: {acc: counts}", "raw_units: {acc: counts, gyr: V}")
    assert parse_session_yaml(ok, source="s.yaml").raw_units["gyr"] == "V"


def test_folder_names_must_match() -> None:
    with pytest.raises(ConfigError, match="but the folder is 'other'"):
        parse_session_yaml(GOOD, source="s.yaml", expect_unit="other")


def test_invalid_yaml_and_non_mapping() -> None:
    with pytest.raises(ConfigError, match="invalid YAML at line"):
        parse_session_yaml("unit: [a\nsession: b\n", source="s.yaml")
    with pytest.raises(ConfigError, match="expected a mapping"):
        parse_session_yaml("- 1\n- 2\n", source="s.yaml")


def test_validate_id_kept() -> None:
    assert validate_id("imu-007") == "imu-007"
    for bad in ("..", ".x", "a/b", "", "a b"):
        with pytest.raises(ValueError):
            validate_id(bad)


def test_scan_datasets(tmp_path: Path) -> None:
    root = tmp_path / "datasets"
    for unit, session in (("b", "s1"), ("a", "s2"), ("a", "s1")):
        (root / unit / session).mkdir(parents=True)
        (root / unit / session / "session.yaml").write_text("x")
    (root / "a" / ".s3.tmp-1").mkdir()
    (root / "a" / ".s3.tmp-1" / "session.yaml").write_text("x")
    found = [(u, s, p.relative_to(root).as_posix()) for u, s, p in scan_datasets(root)]
    assert found == [("a", "s1", "a/s1"), ("a", "s2", "a/s2"), ("b", "s1", "b/s1")]
    assert scan_datasets(tmp_path / "missing") == []
    # a session folder without session.yaml is named, not skipped
    (root / "a" / "no-yaml").mkdir()
    with pytest.raises(ConfigError, match=r"a/no-yaml: session folder without session\.yaml"):
        scan_datasets(root)
    (root / "a" / "no-yaml").rmdir()
    (root / "bad name" / "s").mkdir(parents=True)
    (root / "bad name" / "s" / "session.yaml").write_text("x")
    with pytest.raises(ConfigError, match="invalid unit id 'bad name'"):
        scan_datasets(root)


def test_scan_datasets_refuses_links_leading_outside_the_project(tmp_path: Path) -> None:
    outside = tmp_path / "elsewhere" / "s1"
    outside.mkdir(parents=True)
    (outside / "session.yaml").write_text("x")
    root = tmp_path / "proj" / "datasets"
    (root / "u1").mkdir(parents=True)
    (root / "u1" / "s1").symlink_to(outside, target_is_directory=True)
    with pytest.raises(ConfigError, match=r"u1/s1: symlink to .*elsewhere/s1, outside the project"):
        scan_datasets(root)
    (root / "u1" / "s1").unlink()
    inside = tmp_path / "proj" / "store" / "s1"
    inside.mkdir(parents=True)
    (inside / "session.yaml").write_text("x")
    (root / "u1" / "s1").symlink_to(inside, target_is_directory=True)
    assert [(u, s) for u, s, _ in scan_datasets(root)] == [("u1", "s1")]


def test_hash_helpers(tmp_path: Path) -> None:
    data = b"strapcal" * 100_000
    path = tmp_path / "f.bin"
    path.write_bytes(data)
    assert sha256_bytes(data) == hashlib.sha256(data).hexdigest()
    assert sha256_file(path, chunk=4096) == hashlib.sha256(data).hexdigest()
    a = source_hash({"x": b"1", "y": b"2"})
    assert a == source_hash({"y": b"2", "x": b"1"})
    assert a != source_hash({"x": b"1", "z": b"2"})
    assert a != source_hash({"x": b"1", "y": b"3"})
