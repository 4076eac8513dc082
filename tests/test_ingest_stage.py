"""The ingest.datasets stage: pure bytes in, SAMPLES and SESSIONS out."""

from __future__ import annotations

import io
from dataclasses import replace

import polars as pl
import pytest

from strapcal import protocols
from strapcal.datasets import SessionMeta, dump_session_yaml, sha256_bytes, source_hash
from strapcal.errors import ConfigError, InputError
from strapcal.pipeline.registry import StageContext, get_stage
from strapcal.schemas import SAMPLES, SESSIONS, check_frame
from strapcal.stages.ingest import EXAMPLES, IngestParams, split_sources
from test_ingest_readers import known_frame

META = SessionMeta(
    unit="imu-1",
    session="s1",
    date="2026-12-12",
    sensor_model="si",
    raw_units={"acc": "m/s^2", "gyr": "deg/s", "temp": "degC"},
    sample_rate_hz=100.0,
    protocol="ferraris",
)


def _parquet(frame: pl.DataFrame) -> bytes:
    buf = io.BytesIO()
    frame.write_parquet(buf)
    return buf.getvalue()


def _session(meta: SessionMeta, frame: pl.DataFrame, **extra: bytes) -> dict[str, bytes]:
    files = {"samples.parquet": _parquet(frame), **extra}
    return {
        f"{meta.session}/{name}": data
        for name, data in {**files, "session.yaml": dump_session_yaml(meta).encode()}.items()
    }


def _run(sources: dict[str, bytes], params: IngestParams | None = None) -> dict[str, pl.DataFrame]:
    ctx = StageContext(unit="imu-1", inputs={}, sources=sources, units=("imu-1",))
    out = get_stage("ingest.datasets").func(ctx, params or IngestParams())
    return {k: v for k, v in out.items() if isinstance(v, pl.DataFrame)}


def test_spec() -> None:
    spec = get_stage("ingest.datasets")
    assert spec.sources is True and spec.scope == "unit" and spec.params is IngestParams
    assert set(spec.outputs) == {"samples", "sessions"}


def test_example_contracts_and_protocol_yaml() -> None:
    ctx, params = EXAMPLES["ingest.datasets"]()
    out = get_stage("ingest.datasets").func(ctx, params)
    samples, sessions = out["samples"], out["sessions"]
    assert isinstance(samples, pl.DataFrame) and isinstance(sessions, pl.DataFrame)
    check_frame(samples, SAMPLES, name="ingest.samples")
    check_frame(sessions, SESSIONS, name="ingest.sessions")
    assert samples["session"].unique(maintain_order=True).to_list() == ["s1", "s2"]
    assert samples.equals(samples.sort("session", "t"))
    assert sessions["protocol_yaml"].to_list() == [protocols.dump(protocols.get("ferraris")), None]
    again = get_stage("ingest.datasets").func(*EXAMPLES["ingest.datasets"]())
    assert again["samples"].equals(samples) and again["sessions"].equals(sessions)


def test_samples_and_row_values() -> None:
    frame = known_frame(n=400)
    out = _run({**_session(META, frame), **_session(replace(META, session="s0"), frame.head(50))})
    s = out["samples"]
    assert s.height == 450
    s1 = s.filter(pl.col("session") == "s1")
    assert s1.drop("unit", "session", "step").equals(frame)
    assert s1["unit"].unique().to_list() == ["imu-1"]
    row = out["sessions"].filter(pl.col("session") == "s1").row(0, named=True)
    assert row["acc_raw_unit"] == "m/s^2" and row["gyr_raw_unit"] == "deg/s"
    assert row["sample_rate_hz"] == 100.0 and row["date"] == "2026-12-12"
    files = {k.split("/", 1)[1]: v for k, v in _session(META, frame).items()}
    assert row["source_hash"] == source_hash(files)


def test_protocol_precedence() -> None:
    frame = known_frame(n=200)
    shipped = protocols.dump(protocols.get("ferraris"))
    project = shipped.replace("version: 1", "version: 7", 1)
    own = shipped.replace("name: ferraris", "name: bench_ferraris", 1)
    assert project != shipped and own != shipped
    src = _session(META, frame)
    assert _run(src)["sessions"]["protocol_yaml"][0] == shipped
    with_project = {**src, "protocols/ferraris.yaml": project.encode()}
    assert _run(with_project)["sessions"]["protocol_yaml"][0] == project
    meta = replace(META, protocol="bench_ferraris")
    with_own = {
        **_session(meta, frame, **{"protocol.yaml": own.encode()}),
        "protocols/ferraris.yaml": project.encode(),
    }
    assert _run(with_own)["sessions"]["protocol_yaml"][0] == own
    with pytest.raises(ConfigError, match="is named 'bench_ferraris'"):
        _run(_session(META, frame, **{"protocol.yaml": own.encode()}))
    with pytest.raises(ConfigError, match="unknown protocol 'feraris'.*did you mean ferraris"):
        _run(_session(replace(META, protocol="feraris"), frame))


def test_sessions_param_subset_and_unknown() -> None:
    frame = known_frame(n=200)
    src = {**_session(META, frame), **_session(replace(META, session="s2"), frame)}
    out = _run(src, IngestParams(sessions=("s2",)))
    assert out["sessions"]["session"].to_list() == ["s2"]
    assert out["samples"]["session"].unique().to_list() == ["s2"]
    with pytest.raises(
        ConfigError,
        match="'s2x', which is not a session of unit 'imu-1' "
        "\\(did you mean 's2'\\?\\); sessions: s1, s2",
    ):
        _run(src, IngestParams(sessions=("s2x",)))
    with pytest.raises(ConfigError, match="params.sessions must be a list"):
        IngestParams(sessions="s1")  # type: ignore[arg-type]
    assert IngestParams(sessions=["a", "b"]).sessions == ("a", "b")  # type: ignore[arg-type]


def test_rate_check_and_switch() -> None:
    frame = known_frame(n=400, rate=102.4)
    src = _session(replace(META, sample_rate_hz=204.8), frame)
    with pytest.raises(InputError, match="declared 204.8 Hz but timestamps give 102.4 Hz"):
        _run(src)
    assert _run(src, IngestParams(check_rate=False))["samples"].height == 400


def test_bad_sources() -> None:
    frame = known_frame(n=200)
    with pytest.raises(InputError, match="no sessions"):
        _run({})
    src = _session(replace(META, content_hashes={"samples.parquet": "0" * 64}), frame)
    with pytest.raises(InputError, match="content changed since it was recorded"):
        _run(src)
    data = _parquet(frame)
    good_hash = replace(META, content_hashes={"samples.parquet": sha256_bytes(data)})
    assert _run(_session(good_hash, frame))["samples"].height == 200
    cut = _session(META, frame)
    cut["s1/samples.parquet"] = data[:100]
    with pytest.raises(InputError, match="s1/samples.parquet: not a readable Parquet file"):
        _run(cut)
    unsorted = _session(META, frame.reverse())
    with pytest.raises(InputError, match="not strictly increasing"):
        _run(unsorted)
    bad_yaml = _session(META, frame)
    bad_yaml["s1/session.yaml"] = bad_yaml["s1/session.yaml"].replace(b"notes:", b"note:")
    with pytest.raises(ConfigError, match="unknown field 'note' \\(did you mean 'notes'\\?\\)"):
        _run(bad_yaml)
    with pytest.raises(ConfigError, match="but the folder is 's9'"):
        _run({f"s9/{k.split('/', 1)[1]}": v for k, v in _session(META, frame).items()})


def test_split_sources() -> None:
    sessions, protos = split_sources(
        {
            "a/session.yaml": b"1",
            "a/samples.parquet": b"2",
            "a/sub/x": b"3",
            "protocols/p.yml": b"5",
            "protocols/q.yaml": b"6",
            "top.txt": b"7",
        }
    )
    assert sessions == {"a": {"session.yaml": b"1", "samples.parquet": b"2", "sub/x": b"3"}}
    assert protos == {"p": b"5", "q": b"6"}
    # a session folder without session.yaml is an error naming it, never a silent skip
    with pytest.raises(ConfigError, match=r"^b: session folder without session\.yaml"):
        split_sources({"a/session.yaml": b"1", "b/samples.parquet": b"4"})


def test_simulated_sessions_load_unchanged() -> None:
    from strapcal import sim
    from strapcal.sim.io import session_files

    unit = sim.draw_unit(sim.get_preset("consumer_mems"), unit="imu-1", seed=11)
    simulated = sim.simulate_session(
        unit, protocols.get("ferraris"), session="s1", seed=11, sample_rate_hz=100.0
    )
    files = session_files(simulated)
    out = _run({f"s1/{k}": v for k, v in files.items()})
    got = out["samples"].drop("unit", "session")
    assert got.equals(simulated.samples.select(got.columns))
    row = out["sessions"].row(0, named=True)
    meta = simulated.meta
    assert (row["sensor_model"], row["acc_raw_unit"], row["sample_rate_hz"], row["protocol"]) == (
        meta.sensor_model,
        meta.raw_units["acc"],
        meta.sample_rate_hz,
        "ferraris",
    )
    assert row["source_hash"] == source_hash(files)
