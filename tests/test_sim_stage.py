"""The ``sim.simulate`` stage: contracts, determinism, cache-key inputs, and the written layout."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import polars as pl
import pytest

from strapcal import protocols
from strapcal.errors import ConfigError
from strapcal.pipeline.registry import StageContext, get_stage
from strapcal.pipeline.store import parquet_bytes
from strapcal.protocols import loader
from strapcal.schemas import COEFFICIENTS, SAMPLES, SESSIONS, check_frame
from strapcal.sensors import dump_sensor_model, get_sensor_model, session_sensor_model
from strapcal.sim import draw_unit, get_preset, simulate_session
from strapcal.sim.io import write_session
from strapcal.stages.sim import EXAMPLES, TRUTH_SEGMENTS, SimulateParams, simulate


def _run(params: SimulateParams, unit: str = "sim-0001") -> dict[str, pl.DataFrame]:
    return dict(simulate(StageContext(unit=unit, inputs={}), params))


def test_registered_as_a_unit_source_without_inputs() -> None:
    spec = get_stage("sim.simulate")
    assert spec.scope == "unit" and spec.inputs == () and spec.params is SimulateParams
    assert set(spec.outputs) == {"samples", "sessions", "truth", "truth_segments"}
    assert "strapcal.models" in spec.modules and "strapcal.protocols.loader" in spec.modules


def test_example_outputs_follow_the_contracts_and_are_deterministic() -> None:
    ctx, params = EXAMPLES["sim.simulate"]()
    a = simulate(ctx, params)
    b = simulate(ctx, params)
    for name, contract in (
        ("samples", SAMPLES),
        ("sessions", SESSIONS),
        ("truth", COEFFICIENTS),
        ("truth_segments", TRUTH_SEGMENTS),
    ):
        check_frame(a[name], contract, name=f"sim.simulate.{name}")
        assert parquet_bytes(a[name]) == parquet_bytes(b[name])
    row = a["sessions"].row(0, named=True)
    assert row["protocol_yaml"] == protocols.dump(protocols.get("eighteen_position"))
    assert row["sample_rate_hz"] == 100.0 and row["unit"] == "sim-0001"
    # the session carries its sensor model's document (part of every downstream cache key)
    assert row["sensor_model_yaml"] == dump_sensor_model(get_sensor_model(row["sensor_model"]))


def test_unsigned16_sessions_carry_their_counts_model() -> None:
    out = _run(SimulateParams(preset="unsigned16", protocols=("eighteen_position",)))
    row = out["sessions"].row(0, named=True)
    assert (row["sensor_model"], row["acc_raw_unit"], row["gyr_raw_unit"]) == (
        "consumer_u16",
        "counts",
        "counts",
    )
    assert session_sensor_model(row) is get_sensor_model("consumer_u16")


def test_one_session_per_protocol_with_one_truth_per_unit() -> None:
    params = SimulateParams(protocols=("ferraris", "eighteen_position"), sample_rate_hz=50.0)
    out = _run(params)
    assert out["sessions"]["session"].to_list() == ["eighteen_position", "ferraris"]
    samples = out["samples"]
    assert samples["session"].unique(maintain_order=True).to_list() == [
        "eighteen_position",
        "ferraris",
    ]
    for _, part in samples.group_by("session"):
        assert part["t"].is_sorted()
    truth = out["truth"]
    values = truth.pivot(on="session", index=["sensor", "parameter"], values="value")
    assert (values["ferraris"] == values["eighteen_position"]).all()
    expected = draw_unit(get_preset("paper"), unit="sim-0001", seed=7)
    got = dict(
        truth.filter(pl.col("sensor") == "acc", pl.col("session") == "ferraris")
        .select("parameter", "value")
        .iter_rows()
    )
    assert got["theta_yz"] == expected.acc_params[0]
    other = _run(params, unit="sim-0002")["truth"]
    assert not other["value"].equals(truth["value"])


def test_temperatures_give_one_session_per_set_point() -> None:
    out = _run(
        SimulateParams(
            protocols=("eighteen_position",), sample_rate_hz=20.0, temperatures_c=(10, 40)
        )
    )
    assert out["sessions"]["session"].to_list() == [
        "eighteen_position-T10",
        "eighteen_position-T40",
    ]
    assert out["sessions"]["temperature_setpoint_c"].to_list() == [10.0, 40.0]


def test_key_extra_carries_protocol_and_preset_documents(monkeypatch: pytest.MonkeyPatch) -> None:
    params = SimulateParams(protocols=("eighteen_position",))
    before = params.key_extra()
    assert before["protocols"]["eighteen_position"] == protocols.get("eighteen_position").to_dict()
    assert before["preset"]["name"] == "paper"
    edited = dataclasses.replace(protocols.get("eighteen_position"), version=99)
    monkeypatch.setitem(loader._SHIPPED, "eighteen_position", edited)
    assert params.key_extra() != before


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"preset": "papr"}, "did you mean paper"),
        ({"protocols": ("eighteen_positon",)}, "did you mean eighteen_position"),
        ({"protocols": ()}, "non-empty list"),
        ({"protocols": ("ferraris", "ferraris")}, "twice"),
        ({"sample_rate_hz": 0}, "sample_rate_hz"),
        ({"seed": -1}, "seed"),
        ({"temperatures_c": ("hot",)}, "temperatures_c"),
    ],
)
def test_params_are_validated(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        SimulateParams(**kwargs)  # type: ignore[arg-type]


def test_lists_from_yaml_become_tuples() -> None:
    p = SimulateParams(protocols=["ferraris"], temperatures_c=[10, 20])  # type: ignore[arg-type]
    assert p.protocols == ("ferraris",) and p.temperatures_c == (10.0, 20.0)


def test_written_session_ingests_to_the_stage_output(tmp_path: Path) -> None:
    from strapcal.ingest.session import load_session

    params = SimulateParams(protocols=("ferraris",), sample_rate_hz=50.0)
    out = _run(params)
    truth = draw_unit(get_preset("paper"), unit="sim-0001", seed=7)
    sim = simulate_session(
        truth, protocols.get("ferraris"), session="ferraris", seed=7, sample_rate_hz=50.0
    )
    folder = write_session(tmp_path, sim)
    files = {p.name: p.read_bytes() for p in folder.iterdir()}
    samples, row = load_session(files, unit="sim-0001", session="ferraris")
    assert samples.select(out["samples"].columns).equals(out["samples"])
    assert row["source_hash"] == out["sessions"]["source_hash"][0]
    assert row["protocol_yaml"] == out["sessions"]["protocol_yaml"][0]
