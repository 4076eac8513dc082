"""The ``sim.simulate`` stage: a simulated unit as a source of the pipeline.

Per unit, the truth is drawn once from ``(seed, unit)`` and one session is simulated per protocol
(session id = protocol name), or per protocol and chamber temperature when ``temperatures_c`` is
given (``<protocol>-T<temp>``). Outputs:

``samples``
    SAMPLES contract, sessions stacked sorted by session then ``t``.
``sessions``
    SESSIONS contract, ``protocol_yaml`` the canonical protocol document and ``source_hash`` the
    hash of the session's files as :mod:`strapcal.sim.io` would write them.
``truth``
    COEFFICIENTS contract, method ``truth``, one copy per session (per-axis conversion, triad and
    temperature coefficients; see :func:`strapcal.sim.truth_coefficients`).
``truth_segments``
    The truth segment table (:data:`strapcal.sim.SEGMENT_TRUTH`) with ``unit`` and ``session``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import polars as pl

from strapcal import protocols
from strapcal.errors import ConfigError
from strapcal.ingest.session import session_row
from strapcal.pipeline.registry import StageContext, Table, stage
from strapcal.schemas import COEFFICIENTS, SAMPLES, SESSIONS
from strapcal.sim import (
    SEGMENT_TRUTH,
    get_preset,
    session_id,
    simulate_session,
    truth_coefficients,
)
from strapcal.sim import draw_unit as _draw_unit
from strapcal.sim.io import session_files

__all__ = ["EXAMPLES", "TRUTH_SEGMENTS", "SimulateParams", "simulate"]


@dataclass(frozen=True)
class SimulateParams:
    """Params of ``sim.simulate``.

    Attributes
    ----------
    preset
        Simulator preset (``paper``, ``consumer_mems``, ``tactical``).
    protocols
        Shipped protocol names; one session each.
    seed
        Fleet seed (with the unit id it selects the unit's truth).
    sample_rate_hz
        Sample rate of every session.
    temperatures_c
        Chamber temperatures; empty for one ambient session per protocol.
    """

    preset: str = "paper"
    protocols: tuple[str, ...] = (
        "paper_tilt_sweep",
        "paper_rate_table",
        "eighteen_position",
        "eighteen_rate",
    )
    seed: int = 7
    sample_rate_hz: float = 200.0
    temperatures_c: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.preset, str):
            raise ConfigError(f"sim.simulate: params.preset must be a name, got {self.preset!r}")
        get_preset(self.preset)
        names = self.protocols
        if isinstance(names, str) or not all(isinstance(n, str) for n in names) or not names:
            raise ConfigError(
                f"sim.simulate: params.protocols must be a non-empty list of names, got {names!r}"
            )
        object.__setattr__(self, "protocols", tuple(names))
        for name in self.protocols:
            protocols.get(name)
        if len(set(self.protocols)) != len(self.protocols):
            raise ConfigError(f"sim.simulate: params.protocols lists a name twice: {names!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(
                f"sim.simulate: params.seed must be a non-negative integer, got {self.seed!r}"
            )
        from strapcal.sim.session import check_sample_rate

        rate = self.sample_rate_hz
        if isinstance(rate, bool):
            raise ConfigError(
                f"sim.simulate: params.sample_rate_hz must be a positive number, got {rate!r}"
            )
        rate = check_sample_rate(rate, what="sim.simulate: params.sample_rate_hz")
        object.__setattr__(self, "sample_rate_hz", float(rate))
        temps = self.temperatures_c
        if isinstance(temps, str | int | float) or not all(
            isinstance(t, int | float) and not isinstance(t, bool) and math.isfinite(t)
            for t in temps
        ):
            raise ConfigError(
                f"sim.simulate: params.temperatures_c must be a list of numbers, got {temps!r}"
            )
        object.__setattr__(self, "temperatures_c", tuple(float(t) for t in temps))
        if len(set(self.temperatures_c)) != len(self.temperatures_c):
            raise ConfigError(f"sim.simulate: params.temperatures_c repeats a value: {temps!r}")

    def key_extra(self) -> dict[str, Any]:
        """The canonical preset and protocol documents (editing a protocol changes the key)."""
        return {
            "preset": get_preset(self.preset).to_dict(),
            "protocols": {name: protocols.get(name).to_dict() for name in self.protocols},
        }


#: Schema of the ``truth_segments`` output.
TRUTH_SEGMENTS: dict[str, pl.DataType] = {
    "unit": pl.String(),
    "session": pl.String(),
    **SEGMENT_TRUTH,
}


@stage(
    "sim.simulate",
    params=SimulateParams,
    outputs={
        "samples": Table(SAMPLES),
        "sessions": Table(SESSIONS),
        "truth": Table(COEFFICIENTS),
        "truth_segments": Table(TRUTH_SEGMENTS),
    },
    scope="unit",
    modules=(
        "strapcal.calibration.conversion",
        "strapcal.datasets",
        "strapcal.ingest.checks",
        "strapcal.ingest.readers",
        "strapcal.ingest.session",
        "strapcal.models",
        "strapcal.pipeline.store",
        "strapcal.protocols",
        "strapcal.protocols.loader",
        "strapcal.protocols.model",
        "strapcal.schemas",
        "strapcal.noise.model",
        "strapcal.sensors",
        "strapcal.yamlsafe",
        "strapcal.sim",
        "strapcal.sim.fleet",
        "strapcal.sim.io",
        "strapcal.sim.presets",
        "strapcal.sim.session",
        "strapcal.sim.truth",
    ),
)
def simulate(ctx: StageContext, params: SimulateParams) -> dict[str, pl.DataFrame]:
    """Simulate the unit's sessions: one per protocol (and temperature), truth drawn once."""
    if ctx.unit is None:
        raise ConfigError("sim.simulate runs per unit (foreach: units), not as a collect stage")
    unit = ctx.unit
    truth = _draw_unit(get_preset(params.preset), unit=unit, seed=params.seed)
    temps: list[float | None] = list(params.temperatures_c) or [None]
    samples: list[pl.DataFrame] = []
    sessions: list[dict[str, Any]] = []
    coefs: list[pl.DataFrame] = []
    segments: list[pl.DataFrame] = []
    for name in params.protocols:
        protocol = protocols.get(name)
        for temp in temps:
            sid = session_id(name, temp)
            sim = simulate_session(
                truth,
                protocol,
                session=sid,
                seed=params.seed,
                sample_rate_hz=params.sample_rate_hz,
                temperature_c=temp,
            )
            lead = [pl.lit(unit).alias("unit"), pl.lit(sid).alias("session")]
            samples.append(sim.samples.select(*lead, pl.all()))
            segments.append(sim.segments.select(*lead, pl.all()))
            coefs.append(truth_coefficients(truth, unit=unit, session=sid))
            sessions.append(
                session_row(
                    sim.meta, protocol_yaml=protocols.dump(protocol), files=session_files(sim)
                )
                | {"unit": unit, "session": sid}
            )
    return {
        "samples": pl.concat(samples).sort("session", "t", maintain_order=True),
        "sessions": pl.DataFrame(sessions, schema=SESSIONS).sort("session"),
        "truth": pl.concat(coefs).sort("session", maintain_order=True),
        "truth_segments": pl.concat(segments).sort("session", "step", maintain_order=True),
    }


def _example() -> tuple[StageContext, SimulateParams]:
    return (
        StageContext(unit="sim-0001", inputs={}),
        SimulateParams(protocols=("eighteen_position",), sample_rate_hz=100.0),
    )


EXAMPLES: dict[str, Callable[[], tuple[StageContext, Any]]] = {"sim.simulate": _example}
