"""Protocols as data: shipped schedules, generators, canonical YAML and one-line errors."""

from __future__ import annotations

import builtins
import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from strapcal import protocols
from strapcal.errors import ConfigError
from strapcal.protocols import Protocol

SHIPPED = (
    "paper_tilt_sweep",
    "paper_rate_table",
    "eighteen_position",
    "eighteen_rate",
    "ferraris",
    "handheld",
    "thermal_plateaus",
    "thermal_ramp",
)


def test_names_lists_every_shipped_protocol() -> None:
    assert set(SHIPPED) <= set(protocols.names())
    assert protocols.names() == sorted(protocols.names())


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_protocol_roundtrips_through_canonical_yaml(name: str) -> None:
    p = protocols.get(name)
    assert isinstance(p, Protocol) and p.name == name and p.version >= 1
    text = protocols.dump(p)
    again = protocols.parse(text, source="<dump>")
    assert again == p
    assert protocols.dump(again) == text
    for step in p.steps:
        for vec in (step.gravity, step.rate_axis):
            if vec is not None:
                assert math.isclose(math.hypot(*vec), 1.0, abs_tol=1e-12)


def test_get_does_no_file_io(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("file I/O in protocols.get")

    monkeypatch.setattr(builtins, "open", refuse)
    monkeypatch.setattr(Path, "read_text", refuse)
    monkeypatch.setattr(Path, "read_bytes", refuse)
    assert len(protocols.get("eighteen_position").steps) == 18


def _grav(p: Protocol) -> np.ndarray:
    return np.array([s.gravity for s in p.steps], dtype=float)


def test_paper_tilt_sweep_has_37_poses_per_axis_through_plus_minus_1g() -> None:
    p = protocols.get("paper_tilt_sweep")
    assert len(p.steps) == 3 * 37
    assert all(s.kind == "static" for s in p.steps)
    g = _grav(p)
    for k in range(3):
        sweep = g[37 * k : 37 * (k + 1)]
        # the swept axis reads sin(angle) for -90..+90 deg in 5 deg steps (paper Eq. 9)
        want = np.sin(np.radians(np.arange(-90, 91, 5)))
        np.testing.assert_allclose(sweep[:, k], want, atol=1e-12)
        assert sweep[0, k] == pytest.approx(-1.0) and sweep[-1, k] == pytest.approx(1.0)
        # the tilt is about one axis: one component stays zero
        others = [j for j in range(3) if j != k]
        assert min(np.abs(sweep[:, j]).max() for j in others) < 1e-12


def test_paper_rate_table_has_11_rates_per_axis_spun_vertical() -> None:
    p = protocols.get("paper_rate_table")
    assert len(p.steps) == 33
    for k in range(3):
        block = p.steps[11 * k : 11 * (k + 1)]
        assert [s.rate_dps for s in block] == list(np.arange(-150.0, 151.0, 30.0))
        axis = tuple(float(v) for v in np.eye(3)[k])
        assert all(s.kind == "rate" and s.rate_axis == axis and s.gravity == axis for s in block)


def _directions_18() -> set[tuple[float, ...]]:
    out = set()
    for k in range(3):
        for sign in (1, -1):
            v = np.zeros(3)
            v[k] = sign
            out.add(tuple(np.round(v, 9)))
    for i, j in itertools.combinations(range(3), 2):
        for si, sj in itertools.product((1, -1), repeat=2):
            v = np.zeros(3)
            v[i], v[j] = si / math.sqrt(2), sj / math.sqrt(2)
            out.add(tuple(np.round(v, 9)))
    return out


def test_eighteen_position_is_six_up_down_and_twelve_halfway_poses() -> None:
    p = protocols.get("eighteen_position")
    assert len(p.steps) == 18 and all(s.kind == "static" for s in p.steps)
    got = {tuple(np.round(s.gravity, 9)) for s in p.steps if s.gravity is not None}
    assert got == _directions_18()
    assert all(s.prompt for s in p.steps)


def test_eighteen_rate_spins_about_eighteen_vertical_directions() -> None:
    p = protocols.get("eighteen_rate")
    assert len(p.steps) == 18 and all(s.kind == "rate" for s in p.steps)
    assert {tuple(np.round(s.rate_axis, 9)) for s in p.steps if s.rate_axis} == _directions_18()
    assert all(s.gravity == s.rate_axis and s.rate_dps == 100.0 for s in p.steps)


def test_ferraris_is_six_poses_and_three_full_turns() -> None:
    p = protocols.get("ferraris")
    kinds = [s.kind for s in p.steps]
    assert kinds == ["static"] * 6 + ["rotation"] * 3
    assert [s.label for s in p.steps] == p.options["labels"]
    for k, step in enumerate(p.steps[6:]):
        assert step.angle_deg == -360.0
        assert step.rate_axis == tuple(float(v) for v in np.eye(3)[k])


def test_handheld_poses_have_unknown_gravity_and_free_rotations() -> None:
    p = protocols.get("handheld")
    static = [s for s in p.steps if s.kind == "static"]
    moves = [s for s in p.steps if s.kind == "rotation"]
    # a free schedule: any number of poses; the steps are the nominal 12 after the initial rest
    assert p.free_poses and "n_poses" not in p.options
    assert len(static) == len(moves) + 1 == 13
    assert all(s.gravity is None for s in static)
    assert all(s.angle_deg is None and s.rate_axis is None for s in moves)
    assert [s.label for s in static[1:3]] == ["pose 1", "pose 2"]


def test_thermal_protocols_carry_set_points_and_ramp() -> None:
    p = protocols.get("thermal_plateaus")
    temps = [s.temperature_c for s in p.steps]
    assert all(t is not None for t in temps)
    assert sorted(set(temps)) == [-10.0, 5.0, 25.0, 45.0, 60.0]
    soaks = [s for s in p.steps if s.label.startswith("soak")]
    assert len(soaks) == 5 and all(s.duration_s == 600.0 for s in soaks)
    r = protocols.get("thermal_ramp")
    assert r.options["temperature_ramp_c"] == [-10, 60, -10]
    assert all(s.kind == "static" for s in r.steps)


DOC = """\
name: custom
version: 2
description: a user protocol
sensor: acc
steps:
  - {kind: static, duration_s: 1, gravity: +z}
  - {kind: static, duration_s: 1, gravity: [0.7071, 0.7071, 0]}
  - sweep: {kind: rate, axis: -y, from_dps: -20, to_dps: 20, step_dps: 10, duration_s: 2}
  - repeat:
      temperatures_c: [10, 40]
      soak_s: 30
      steps:
        - {kind: static, duration_s: 2, gravity: -x, label: 'down {i} at {t}'}
"""


def test_generators_expand_and_vectors_normalise() -> None:
    p = protocols.parse(DOC, source="custom.yaml")
    assert p.name == "custom" and p.version == 2 and p.sensor == "acc"
    assert len(p.steps) == 2 + 5 + 2 * 2
    assert math.hypot(*p.steps[1].gravity) == pytest.approx(1.0, abs=1e-15)
    rates = p.steps[2:7]
    assert [s.rate_dps for s in rates] == [-20.0, -10.0, 0.0, 10.0, 20.0]
    assert all(s.rate_axis == (0.0, -1.0, 0.0) == s.gravity for s in rates)
    tail = p.steps[7:]
    assert [s.temperature_c for s in tail] == [10.0, 10.0, 40.0, 40.0]
    assert [s.duration_s for s in tail] == [30.0, 2.0, 30.0, 2.0]
    assert tail[0].gravity == (-1.0, 0.0, 0.0)  # the soak holds the first pose
    assert tail[3].label == "down 2 at 40"


def _error(text: str, source: str = "my_proto.yaml") -> str:
    with pytest.raises(ConfigError) as info:
        protocols.parse(text, source=source)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(source)
    return msg


HEAD = "name: bad\nversion: 1\nsteps:\n  - {kind: static, duration_s: 1, gravity: +z}\n"


def test_unknown_step_kind_lists_valid_kinds() -> None:
    msg = _error(HEAD + "  - {kind: spin, duration_s: 1}\n")
    assert "steps[1]" in msg and "'spin'" in msg
    assert all(k in msg for k in ("static", "rate", "rotation"))


def test_unknown_key_suggests_the_right_one() -> None:
    msg = _error(HEAD + "  - {kind: static, duration: 1, gravity: +z}\n")
    assert "steps[1]" in msg and "'duration'" in msg and "did you mean 'duration_s'" in msg
    msg = _error("name: bad\nversion: 1\nstep: []\n")
    assert "'step'" in msg and "did you mean 'steps'" in msg


def test_non_unit_vector_is_refused_with_its_norm() -> None:
    msg = _error(HEAD + "  - {kind: static, duration_s: 1, gravity: [1, 1, 0]}\n")
    assert "steps[1]" in msg and "gravity" in msg and "1.41421" in msg
    msg = _error(HEAD + "  - {kind: static, duration_s: 1, gravity: up}\n")
    assert "axis expression" in msg


def test_missing_fields_are_named() -> None:
    assert "missing field 'duration_s'" in _error(HEAD + "  - {kind: static}\n")
    msg = _error(HEAD + "  - {kind: rate, duration_s: 1, rate_dps: 5}\n")
    assert "steps[1]" in msg and "'rate_axis'" in msg
    assert "missing field 'version'" in _error("name: bad\nsteps: []\n")
    msg = _error(HEAD + "  - {kind: rotation, duration_s: 1, angle_deg: 90}\n")
    assert "'rate_axis'" in msg


def test_kind_specific_fields_and_generator_errors() -> None:
    msg = _error(HEAD + "  - {kind: static, duration_s: 1, rate_dps: 3}\n")
    assert "static step takes no 'rate_dps'" in msg
    msg = _error(
        HEAD + "  - sweep: {kind: static, axis: x, from_deg: 0, to_deg: 7, step_deg: 5,"
        " duration_s: 1}\n"
    )
    assert "steps[1]" in msg and "whole number of steps" in msg
    msg = _error(HEAD + "  - repeat: {times: 2, temperatures_c: [1], steps: []}\n")
    assert "exactly one of" in msg
    msg = _error(
        HEAD
        + "  - repeat:\n      times: 2\n      steps:\n        - {kind: static, duration_s: -1}\n"
    )
    assert "steps[1].repeat.steps[0]" in msg and "duration_s" in msg
    assert "not valid YAML" in _error("name: [unclosed\n")


def test_unknown_protocol_suggests_names() -> None:
    with pytest.raises(ConfigError, match=r"unknown protocol 'ferari' \(did you mean ferraris"):
        protocols.get("ferari")


def test_read_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "mine.yaml"
    path.write_text(HEAD + "  - {kind: static, duration_s: 0, gravity: +z}\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"mine\.yaml: steps\[1\]: duration_s must be > 0"):
        protocols.read(path)
    with pytest.raises(ConfigError, match="cannot read"):
        protocols.read(tmp_path / "absent.yaml")


_FREE_HEAD = "name: free\nversion: 1\noptions: {free_poses: true}\nsteps:\n"
_REST = "- {kind: static, duration_s: 5}\n"
_MOVE = "- {kind: rotation, duration_s: 2}\n"
_POSE = "- {kind: static, duration_s: 3}\n"


def test_free_poses_protocol_parses_and_roundtrips() -> None:
    p = protocols.parse(_FREE_HEAD + _REST + _MOVE + _POSE, source="<free>")
    assert p.free_poses and len(p.steps) == 3
    assert protocols.parse(protocols.dump(p), source="<dump>") == p
    assert not protocols.get("ferraris").free_poses


@pytest.mark.parametrize(
    ("head", "steps", "message"),
    [
        ("options: {free_poses: 1}\n", _REST + _MOVE + _POSE, "options.free_poses: must be true"),
        (
            "options: {free_poses: true, n_poses: 3}\n",
            _REST + _MOVE + _POSE,
            "options.n_poses: a free_poses protocol takes any number of poses; remove n_poses",
        ),
        ("options: {free_poses: true}\n", _MOVE + _POSE, "steps[0]: a free_poses protocol starts"),
        ("options: {free_poses: true}\n", _REST, "at least one free rotation and one pose"),
        ("options: {free_poses: true}\n", _REST + _POSE + _MOVE, "expected a rotation step"),
        (
            "options: {free_poses: true}\n",
            _REST + "- {kind: rotation, duration_s: 2, rate_axis: +z, angle_deg: 90}\n" + _POSE,
            "remove rate_axis and angle_deg",
        ),
        (
            "options: {free_poses: true}\n",
            _REST + _MOVE + "- {kind: static, duration_s: 3, gravity: +z}\n",
            "unknown gravity; remove gravity",
        ),
        (
            "options: {free_poses: true}\n",
            _REST + "- {kind: rate, duration_s: 2, rate_axis: +z, rate_dps: 30}\n" + _POSE,
            "expected a rotation step, got 'rate'",
        ),
    ],
)
def test_free_poses_protocol_errors_are_one_line(head: str, steps: str, message: str) -> None:
    text = "name: free\nversion: 1\n" + head + "steps:\n" + steps
    with pytest.raises(ConfigError) as exc:
        protocols.parse(text, source="<free>")
    assert message in str(exc.value) and str(exc.value).startswith("<free>: ")
    assert "\n" not in str(exc.value)
