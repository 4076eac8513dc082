"""Fleets: many units, each with one session per protocol (and chamber temperature).

Unit ids are ``sim-0001``, ``sim-0002``, ...; session ids are the protocol name, or
``<protocol>-T<temp>`` when sessions are simulated at several temperatures (e.g.
``eighteen_position-T40``, ``eighteen_position-T-10``). Each unit's truth is drawn once from
``(seed, unit)`` and shared by all its sessions.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

from strapcal.errors import ConfigError
from strapcal.protocols.model import Protocol
from strapcal.sim.presets import Preset
from strapcal.sim.session import SimOptions, SimSession, simulate_session
from strapcal.sim.truth import draw_unit

__all__ = [
    "MAX_REPEATS",
    "MAX_UNITS",
    "FleetSession",
    "plan_fleet",
    "session_id",
    "simulate_fleet",
    "unit_ids",
]

#: Most units one simulated fleet may have (the benchmarks go to 1000).
MAX_UNITS = 100_000
#: Most sessions per protocol and temperature.
MAX_REPEATS = 1000


def unit_ids(n: int, *, prefix: str = "sim") -> list[str]:
    """``["sim-0001", ...]`` (at least four digits).

    >>> unit_ids(2)
    ['sim-0001', 'sim-0002']
    """
    if not 1 <= n <= MAX_UNITS:
        raise ConfigError(f"number of units must be in [1, {MAX_UNITS}], got {n}")
    width = max(4, len(str(n)))
    return [f"{prefix}-{k:0{width}d}" for k in range(1, n + 1)]


def session_id(protocol: str, temperature_c: float | None, *, repeat: int | None = None) -> str:
    """Session id of a protocol at an optional temperature and repetition number.

    >>> session_id("eighteen_position", 40.0), session_id("ferraris", None, repeat=2)
    ('eighteen_position-T40', 'ferraris-s2')
    """
    out = protocol if temperature_c is None else f"{protocol}-T{temperature_c:g}"
    return out if repeat is None else f"{out}-s{repeat}"


@dataclass(frozen=True)
class FleetSession:
    """One session of a fleet (its unit and session ids are in ``session.meta``)."""

    index: int
    total: int
    session: SimSession


def simulate_fleet(
    preset: Preset,
    protocols: Sequence[Protocol],
    *,
    units: Sequence[str],
    seed: int,
    sample_rate_hz: float | None = None,
    temperatures_c: Sequence[float] = (),
    repeats: int = 1,
    options: SimOptions | None = None,
) -> Iterator[FleetSession]:
    """Lazily simulate every (unit, protocol, temperature) session, unit by unit.

    Parameters
    ----------
    preset
        Distribution the units are drawn from.
    protocols
        One session per protocol (per temperature).
    units
        Unit ids (:func:`unit_ids`).
    seed
        Fleet seed.
    sample_rate_hz
        Sample rate (default: the preset's).
    temperatures_c
        Chamber temperatures; empty for one session per protocol at ambient.
    repeats
        Sessions per protocol and temperature (ids get ``-s<k>`` when more than one).
    options
        Simulation options.

    Yields
    ------
    FleetSession
        In order unit, protocol, temperature; ``index``/``total`` count sessions.
    """
    if not protocols:
        raise ConfigError("simulate_fleet needs at least one protocol")
    plan = plan_fleet(protocols, units=units, temperatures_c=temperatures_c, repeats=repeats)

    def run() -> Iterator[FleetSession]:
        truth = None
        for k, (unit, protocol, temp, rep) in enumerate(plan):
            if truth is None or truth.unit != unit:
                truth = draw_unit(preset, unit=unit, seed=seed)
            session = simulate_session(
                truth,
                protocol,
                session=session_id(protocol.name, temp, repeat=rep),
                seed=seed,
                sample_rate_hz=sample_rate_hz,
                temperature_c=temp,
                options=options,
            )
            yield FleetSession(index=k, total=len(plan), session=session)

    return run()


def plan_fleet(
    protocols: Sequence[Protocol],
    *,
    units: Sequence[str],
    temperatures_c: Sequence[float] = (),
    repeats: int = 1,
) -> list[tuple[str, Protocol, float | None, int | None]]:
    """Every (unit, protocol, temperature, repeat) of a fleet, in simulation order; ``repeat`` is
    ``None`` when ``repeats`` is 1. Session ids follow from :func:`session_id`."""
    if not 1 <= repeats <= MAX_REPEATS:
        raise ConfigError(f"sessions per protocol must be in [1, {MAX_REPEATS}], got {repeats}")
    temps: list[float | None] = list(temperatures_c) if temperatures_c else [None]
    reps: list[int | None] = [None] if repeats == 1 else list(range(1, repeats + 1))
    return [(u, p, t, r) for u in units for p in protocols for t in temps for r in reps]
