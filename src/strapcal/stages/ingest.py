"""The ``ingest.datasets`` stage: a unit's session folders (bytes) to SAMPLES and SESSIONS tables."""

from __future__ import annotations

import io
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import polars as pl

from strapcal.datasets import (
    NO_PROTOCOL,
    SAMPLES_FILE,
    SESSION_FILE,
    SessionMeta,
    dump_session_yaml,
    missing_session_file,
)
from strapcal.errors import ConfigError, InputError
from strapcal.pipeline.registry import StageContext, Table, stage
from strapcal.schemas import SAMPLES, SESSIONS

__all__ = ["EXAMPLES", "IngestParams", "ingest_datasets", "split_sources"]

_PROTOCOLS_DIR = "protocols"


@dataclass(frozen=True)
class IngestParams:
    """Params of ``ingest.datasets``.

    Attributes
    ----------
    sessions
        Session ids to ingest; empty means every session of the unit.
    check_rate
        Refuse a session whose declared ``sample_rate_hz`` the timestamps contradict by > 1 %.
    """

    sessions: tuple[str, ...] = ()
    check_rate: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.sessions, str) or not all(isinstance(s, str) for s in self.sessions):
            raise ConfigError(
                f"ingest.datasets: params.sessions must be a list of session ids, got {self.sessions!r}"
            )
        object.__setattr__(self, "sessions", tuple(self.sessions))
        if not isinstance(self.check_rate, bool):
            raise ConfigError(
                f"ingest.datasets: params.check_rate must be true or false, got {self.check_rate!r}"
            )


def split_sources(
    sources: Mapping[str, bytes],
) -> tuple[dict[str, dict[str, bytes]], dict[str, bytes]]:
    """Split ``ctx.sources`` into per-session files and project protocols.

    Returns
    -------
    sessions, protocols
        ``{session: {file name: bytes}}`` for every session folder (files in sub-folders keep
        their relative path), and ``{protocol name: bytes}`` for ``protocols/<name>.yaml`` (or
        ``.yml``). A session folder named ``protocols`` is not possible (the name is taken by
        the project's protocol folder).

    Raises
    ------
    ConfigError
        A session folder without session.yaml: it is never dropped without a word.
    """
    sessions: dict[str, dict[str, bytes]] = {}
    protocols: dict[str, bytes] = {}
    for path, data in sources.items():
        head, sep, rest = path.partition("/")
        if not sep:
            continue
        if head == _PROTOCOLS_DIR and "/" not in rest and rest.endswith((".yaml", ".yml")):
            protocols[rest.rsplit(".", 1)[0]] = data
            continue
        sessions.setdefault(head, {})[rest] = data
    for name, files in sorted(sessions.items()):
        if SESSION_FILE not in files:
            raise missing_session_file(name)
    return sessions, protocols


@stage(
    "ingest.datasets",
    params=IngestParams,
    outputs={"samples": Table(SAMPLES), "sessions": Table(SESSIONS)},
    sources=True,
    scope="unit",
    modules=(
        "strapcal.calibration.conversion",
        "strapcal.datasets",
        "strapcal.ingest.checks",
        "strapcal.ingest.readers",
        "strapcal.ingest.session",
        "strapcal.models",
        "strapcal.protocols",
        "strapcal.protocols.loader",
        "strapcal.protocols.model",
        "strapcal.schemas",
        "strapcal.noise.model",
        "strapcal.sensors",
        "strapcal.yamlsafe",
    ),
)
def ingest_datasets(ctx: StageContext, params: IngestParams) -> dict[str, pl.DataFrame]:
    """Read and check a unit's recorded sessions: samples (stacked by session, t) and metadata.

    ``sessions.protocol_yaml`` is the session's own protocol.yaml, else the project's
    ``protocols/<name>.yaml``, else the shipped protocol (null for protocol ``none``).
    ``sessions.sensor_model_yaml`` is the document of the session's sensor model (a shipped
    model, or a sensor-model file in the session folder or among the project's source files;
    null for ``none`` or a free label).
    """
    from strapcal.ingest.session import load_session

    unit = ctx.unit or ""
    by_session, protocols = split_sources(ctx.sources)
    wanted = list(params.sessions) or sorted(by_session)
    if not wanted:
        raise InputError(
            f"datasets/{unit}: no sessions (no <session>/session.yaml); import one with "
            "`strapcal import`"
        )
    missing = [s for s in wanted if s not in by_session]
    if missing:
        import difflib

        close = difflib.get_close_matches(missing[0], sorted(by_session), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ConfigError(
            f"ingest.datasets: params.sessions names {missing[0]!r}, which is not a session of "
            f"unit {unit!r}{hint}; sessions: {', '.join(sorted(by_session)) or 'none'}"
        )
    project_files = {
        path: data for path, data in ctx.sources.items() if path.partition("/")[0] not in by_session
    }
    frames, rows = [], []
    for name in sorted(set(wanted)):
        samples, row = load_session(
            by_session[name],
            unit=unit,
            session=name,
            project_protocols=protocols,
            project_files=project_files,
            check_rate=params.check_rate,
        )
        frames.append(samples)
        rows.append(row)
    return {
        "samples": pl.concat(frames, how="vertical").sort("session", "t", maintain_order=True),
        "sessions": pl.DataFrame(rows, schema=SESSIONS, orient="row"),
    }


def _example() -> tuple[StageContext, IngestParams]:
    rate = 100.0
    n = 200
    t = pl.int_range(n, eager=True).cast(pl.Float64) / rate
    frame = pl.DataFrame(
        {
            "t": t,
            "acc_x": 0.0,
            "acc_y": 0.0,
            "acc_z": 9.80665,
            "gyr_x": 0.1,
            "gyr_y": -0.2,
            "gyr_z": 0.05,
            "temp_c": 25.0,
            "step": pl.Series([0] * (n // 2) + [1] * (n - n // 2), dtype=pl.Int32),
        }
    )
    buf = io.BytesIO()
    frame.write_parquet(buf)
    sources: dict[str, bytes] = {}
    for session, protocol in (("s1", "ferraris"), ("s2", NO_PROTOCOL)):
        meta = SessionMeta(
            unit="imu-1",
            session=session,
            date="2026-12-12",
            sensor_model="si",
            raw_units={"acc": "m/s^2", "gyr": "deg/s", "temp": "degC"},
            sample_rate_hz=rate,
            protocol=protocol,
        )
        sources[f"{session}/{SAMPLES_FILE}"] = buf.getvalue()
        sources[f"{session}/{SESSION_FILE}"] = dump_session_yaml(meta).encode()
    ctx = StageContext(
        unit="imu-1", inputs={}, sources=sources, units=("imu-1",), project="example"
    )
    return ctx, IngestParams()


EXAMPLES: dict[str, Callable[[], tuple[StageContext, Any]]] = {"ingest.datasets": _example}
