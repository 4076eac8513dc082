"""Sample sources of the device emulator: what the emulated unit senses, block by block.

A source yields raw samples (the simulator's raw units: duty cycle, volts, counts, ...) for a
protocol step; the emulator asks for more while the operator has not advanced, and every block
is drawn with its own sub-seed (``SeedSequence([seed, step, block])``), so a replay is identical.

Pure: no I/O, no clock, no global RNG.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any
from typing import Protocol as TypingProtocol

import numpy as np
from numpy.typing import NDArray

from strapcal.protocols.model import Protocol, Step
from strapcal.sensors import get_sensor_model
from strapcal.serial.wire import CHANNELS

__all__ = ["NominalSource", "SampleSource", "SimSource"]


class SampleSource(TypingProtocol):
    """What the emulator streams: ``block(step=, block=)`` returns (n, 7) raw samples."""

    sensor_model: str
    raw_units: dict[str, str]
    sample_rate_hz: float

    def block(self, *, step: int, block: int) -> NDArray[np.float64]: ...


@dataclass(frozen=True)
class NominalSource:
    """An ideal unit of ``sensor_model``: the nominal conversion plus white noise.

    ``noise_g`` / ``noise_dps`` are the per-sample standard deviations in g and deg/s.
    """

    protocol: Protocol
    sensor_model: str
    sample_rate_hz: float
    seed: int
    block_s: float = 1.0
    noise_g: float = 0.002
    noise_dps: float = 0.05
    temp_c: float = 25.0

    @property
    def raw_units(self) -> dict[str, str]:
        model = get_sensor_model(self.sensor_model)
        return {"acc": model.acc.raw_unit, "gyr": model.gyr.raw_unit, "temp": "degC"}

    def block(self, *, step: int, block: int) -> NDArray[np.float64]:
        s = self.protocol.steps[step]
        model = get_sensor_model(self.sensor_model)
        n = max(1, round(self.block_s * self.sample_rate_hz))
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, step, block]))
        g = np.asarray(s.gravity if s.gravity is not None else (0.0, 0.0, 1.0))
        w = np.zeros(3)
        if s.kind == "rate" and s.rate_axis is not None and s.rate_dps is not None:
            w = np.asarray(s.rate_axis) * s.rate_dps
        acc_g = g[None, :] + self.noise_g * rng.standard_normal((n, 3))
        gyr_dps = w[None, :] + self.noise_dps * rng.standard_normal((n, 3))
        out = np.empty((n, len(CHANNELS)))
        out[:, 0:3] = model.acc.offset + model.acc.scale * acc_g
        out[:, 3:6] = model.gyr.offset + model.gyr.scale * gyr_dps
        out[:, 6] = self.temp_c
        return out


class SimSource:
    """The simulator as a fake unit: each step simulated as a one-step protocol per block.

    Parameters
    ----------
    preset, unit, seed
        Passed to ``strapcal.sim.get_preset`` / ``draw_unit`` (the unit's true coefficients).
    protocol
        The schedule the emulator follows.
    sample_rate_hz
        Device sample rate (``None``: the preset's).
    block_s
        Length of the extra blocks generated while the operator has not advanced.
    hold_s
        The first block of a step lasts the step's nominal duration plus ``hold_s`` (one
        simulated pose, so a take usually lies inside one block; every later block is a new
        simulated placement in the same commanded pose, with its own mount error).
    session
        Session id given to the simulator.
    """

    def __init__(
        self,
        *,
        preset: str,
        unit: str,
        seed: int,
        protocol: Protocol,
        sample_rate_hz: float | None = None,
        block_s: float = 5.0,
        hold_s: float = 15.0,
        session: str = "emulated",
    ) -> None:
        from strapcal import sim

        self.preset_name = preset
        self.unit = unit
        self.seed = seed
        self.protocol = protocol
        self.session = session
        self.block_s = block_s
        self.hold_s = hold_s
        self._sim: Any = sim
        self.preset = sim.get_preset(preset)
        self.truth = sim.draw_unit(self.preset, unit=unit, seed=seed)
        probe = self._simulate(0, 0, duration_s=min(0.05, protocol.steps[0].duration_s))
        meta = probe.meta
        self.sensor_model: str = meta.sensor_model
        self.raw_units: dict[str, str] = dict(meta.raw_units)
        self.sample_rate_hz: float = float(
            sample_rate_hz if sample_rate_hz is not None else meta.sample_rate_hz
        )
        self._rate_arg = sample_rate_hz

    def _simulate(self, step: int, block: int, *, duration_s: float) -> Any:
        s: Step = replace(self.protocol.steps[step], duration_s=duration_s)
        one = Protocol(
            name=self.protocol.name,
            version=self.protocol.version,
            description=self.protocol.description,
            steps=(s,),
            sensor=self.protocol.sensor,
            options=self.protocol.options,
        )
        sub = int(np.random.SeedSequence([self.seed, step, block]).generate_state(1)[0])
        kwargs: dict[str, Any] = {"session": self.session, "seed": sub}
        rate = getattr(self, "_rate_arg", None)
        if rate is not None:
            kwargs["sample_rate_hz"] = rate
        return self._sim.simulate_session(self.truth, one, **kwargs)

    def sim_session(self, *, step: int, block: int) -> Any:
        """The simulated session (``SimSession``) behind ``block(step=, block=)``."""
        duration = (
            self.protocol.steps[step].duration_s + self.hold_s if block == 0 else self.block_s
        )
        return self._simulate(step, block, duration_s=duration)

    def block(self, *, step: int, block: int) -> NDArray[np.float64]:
        duration = (
            self.protocol.steps[step].duration_s + self.hold_s if block == 0 else self.block_s
        )
        samples = self._simulate(step, block, duration_s=duration).samples
        out = np.column_stack([samples[c].to_numpy().astype(np.float64) for c in CHANNELS])
        return np.nan_to_num(out, nan=0.0)

    def truth_coefficients(self, *, session: str) -> Any:
        """The simulator's true coefficients of this unit (``method == "truth"`` rows)."""
        return self._sim.truth_coefficients(self.truth, unit=self.unit, session=session)
