"""Drawing simulated units and expressing their truth as coefficients.

A unit's truth (:class:`UnitTruth`) has two layers, as in the reference paper:

* the per-axis raw conversion (Eq. 9-10 and 16-17): ``D_out = S_f F_o / g0 + b`` and
  ``V_out = S_f w_o + b`` with ``S_f`` per g or per deg/s and ``b`` in raw units;
* the triad models of :mod:`strapcal.models` (Eq. 14 and 15) on the per-axis outputs ``F_o``,
  ``w_o`` obtained with the *true* per-axis conversion.

A fit that converts raw data with another per-axis conversion (the nominal datasheet one, or its
own per-axis estimates) sees exactly equivalent triad parameters: :func:`equivalent_triad` gives
them, and :func:`truth_coefficients` reports either form.

Serialisation: :meth:`UnitTruth.to_dict` leaves out the long-correlation noise fields
(:data:`strapcal.sim.presets.DRIFT_FIELDS`) when the unit has none, so a truth without them is
written exactly as before those fields existed; :meth:`UnitTruth.from_dict` reads either form
(missing fields take their defaults, i.e. no long-correlation noise).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any, Literal

import numpy as np
import polars as pl
from numpy.typing import NDArray

from strapcal.errors import ConfigError
from strapcal.models import ACC_PARAMS, ACC_UOM, G0, GYR_PARAMS, GYR_UOM
from strapcal.schemas import AXES, COEFFICIENTS
from strapcal.sensors import get_sensor_model
from strapcal.sim.presets import DRIFT_FIELDS, DriftNoise, Preset, check_drift_fields

__all__ = [
    "UnitTruth",
    "draw_unit",
    "equivalent_triad",
    "stable_int",
    "truth_coefficients",
]

Array = NDArray[np.float64]
Vec3 = tuple[float, float, float]


def stable_int(text: str) -> int:
    """A stable 64-bit integer of ``text`` (sha256; never Python's salted ``hash``).

    >>> stable_int("sim-0001") == stable_int("sim-0001")
    True
    """
    return int.from_bytes(hashlib.sha256(text.encode("utf-8")).digest()[:8], "little")


@dataclass(frozen=True)
class UnitTruth(DriftNoise):
    """The true coefficients of one simulated unit (see module docstring).

    Vectors are tuples (x, y, z); triad parameter vectors follow
    :data:`strapcal.models.ACC_PARAMS` / :data:`strapcal.models.GYR_PARAMS`. ``*_tc1``/``*_tc2``
    are the linear/quadratic temperature coefficients of each triad parameter in
    ``(T - t_ref_c)``; ``*_hyst`` the bias hysteresis amplitudes; ``gyr_g_sens`` the 3x3 gyro
    g-sensitivity matrix (deg/s per g, row-major) acting on the platform-frame specific force.
    The last six fields are the long-correlation noise of :class:`strapcal.sim.Preset` (bias
    instability floor, its correlation time and random walk per sensor; 0 for none).
    """

    unit: str
    preset: str
    sensor_model: str
    acc_raw_unit: str
    gyr_raw_unit: str
    acc_sf: Vec3
    acc_braw: Vec3
    gyr_sf: Vec3
    gyr_braw: Vec3
    acc_params: tuple[float, ...]
    gyr_params: tuple[float, ...]
    acc_tc1: tuple[float, ...]
    acc_tc2: tuple[float, ...]
    gyr_tc1: tuple[float, ...]
    gyr_tc2: tuple[float, ...]
    acc_hyst: Vec3
    gyr_hyst: Vec3
    hysteresis_span_c: float
    gyr_g_sens: tuple[float, ...]
    acc_noise_density: float
    acc_bandwidth_hz: float
    gyr_noise_density: float
    gyr_bandwidth_hz: float
    acc_quant: float
    gyr_quant: float
    acc_rails: tuple[float, float]
    gyr_rails: tuple[float, float]
    thermal_tau_s: float
    temp_noise_c: float
    temp_quant_c: float
    t_ref_c: float
    sample_rate_hz: float
    seed: int

    def __post_init__(self) -> None:
        check_drift_fields(f"unit truth {self.unit!r}", self)

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form (lists for tuples; infinite rails as ``None``).

        The long-correlation noise fields are left out when :attr:`drift` is false (the form
        written before they existed)."""
        out: dict[str, Any] = {}
        for key, value in asdict(self).items():
            if key in DRIFT_FIELDS and not self.drift:
                continue
            if isinstance(value, tuple):
                value = [None if isinstance(v, float) and not np.isfinite(v) else v for v in value]
            out[key] = value
        return out

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any], *, where: str = "unit truth") -> UnitTruth:
        """The truth written by :meth:`to_dict` (also without the long-correlation fields).

        ``where`` names the source in error messages (e.g. the truth file and its key).

        Raises
        ------
        ConfigError
            A field is missing, unknown or of the wrong type.
        """
        if not isinstance(doc, Mapping):
            raise ConfigError(f"{where}: expected a mapping of truth fields, got {doc!r}")
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(doc) - set(known))
        if unknown:
            raise ConfigError(f"{where}: unknown field(s) {', '.join(map(str, unknown))}")
        missing = [k for k in known if k not in doc and k not in DRIFT_FIELDS]
        if missing:
            raise ConfigError(f"{where}: missing field(s) {', '.join(missing)}")
        values: dict[str, Any] = {}
        for name, value in doc.items():
            try:
                values[name] = _from_json(name, value)
            except (TypeError, ValueError):
                raise ConfigError(f"{where}: field {name} has an invalid value {value!r}") from None
        return cls(**values)

    @property
    def thermal(self) -> bool:
        """Whether any temperature coefficient or hysteresis amplitude is non-zero."""
        return any(
            v != 0.0
            for v in (
                *self.acc_tc1,
                *self.acc_tc2,
                *self.gyr_tc1,
                *self.gyr_tc2,
                *self.acc_hyst,
                *self.gyr_hyst,
            )
        )


_STR_FIELDS = ("unit", "preset", "sensor_model", "acc_raw_unit", "gyr_raw_unit")
_RAILS = ("acc_rails", "gyr_rails")


def _from_json(name: str, value: Any) -> Any:
    """One field of :meth:`UnitTruth.from_dict` back to its Python type."""
    if name in _STR_FIELDS:
        if not isinstance(value, str):
            raise TypeError(name)
        return value
    if name == "seed":
        if isinstance(value, bool) or not isinstance(value, int):
            raise TypeError(name)
        return value
    if isinstance(value, list | tuple):
        if name in _RAILS:
            if len(value) != 2:
                raise ValueError(name)
            low, high = value
            return (
                -math.inf if low is None else _num(low),
                math.inf if high is None else _num(high),
            )
        return tuple(_num(v) for v in value)
    return _num(value)


def _num(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TypeError(value)
    return float(value)


def _draw(rng: np.random.Generator, mean: tuple[float, ...], sd: tuple[float, ...]) -> Array:
    return np.asarray(mean, dtype=np.float64) + rng.standard_normal(len(mean)) * np.asarray(
        sd, dtype=np.float64
    )


def _vec3(a: Array) -> Vec3:
    return (float(a[0]), float(a[1]), float(a[2]))


def _tup(a: Array) -> tuple[float, ...]:
    return tuple(float(v) for v in np.ravel(a))


def draw_unit(preset: Preset, *, unit: str, seed: int) -> UnitTruth:
    """Draw one unit's truth from ``preset``.

    Parameters
    ----------
    preset
        The distribution (:func:`strapcal.sim.get_preset`).
    unit
        The unit id; with ``seed`` it selects the draw (``SeedSequence([seed, stable_int(unit)])``),
        so a unit's truth does not depend on which other units are drawn.
    seed
        Fleet seed.

    Returns
    -------
    UnitTruth

    Examples
    --------
    >>> from strapcal.sim import get_preset
    >>> a = draw_unit(get_preset("paper"), unit="sim-0001", seed=7)
    >>> a == draw_unit(get_preset("paper"), unit="sim-0001", seed=7)
    True
    >>> a.acc_sf == draw_unit(get_preset("paper"), unit="sim-0002", seed=7).acc_sf
    False
    """
    model = get_sensor_model(preset.sensor_model)
    streams = np.random.SeedSequence([int(seed), stable_int(unit)]).spawn(4)
    rng_axis, rng_triad, rng_thermal, rng_misc = (np.random.default_rng(s) for s in streams)
    acc_sf = _draw(rng_axis, preset.acc_sf_mean, preset.acc_sf_sd)
    acc_braw = _draw(rng_axis, preset.acc_braw_mean, preset.acc_braw_sd)
    gyr_sf = _draw(rng_axis, preset.gyr_sf_mean, preset.gyr_sf_sd)
    gyr_braw = _draw(rng_axis, preset.gyr_braw_mean, preset.gyr_braw_sd)
    acc_params = _draw(rng_triad, preset.acc_triad_mean, preset.acc_triad_sd)
    gyr_params = _draw(rng_triad, preset.gyr_triad_mean, preset.gyr_triad_sd)
    zeros = (0.0,) * 12
    acc_tc1 = _draw(rng_thermal, zeros, preset.acc_tc1_sd)
    acc_tc2 = _draw(rng_thermal, zeros, preset.acc_tc2_sd)
    gyr_tc1 = _draw(rng_thermal, zeros, preset.gyr_tc1_sd)
    gyr_tc2 = _draw(rng_thermal, zeros, preset.gyr_tc2_sd)
    acc_hyst = rng_thermal.standard_normal(3) * preset.acc_hyst_sd
    gyr_hyst = rng_thermal.standard_normal(3) * preset.gyr_hyst_sd
    g_sens = rng_misc.standard_normal(9) * preset.gyr_g_sens_sd
    return UnitTruth(
        unit=unit,
        preset=preset.name,
        sensor_model=preset.sensor_model,
        acc_raw_unit=model.acc.raw_unit,
        gyr_raw_unit=model.gyr.raw_unit,
        acc_sf=_vec3(acc_sf),
        acc_braw=_vec3(acc_braw),
        gyr_sf=_vec3(gyr_sf),
        gyr_braw=_vec3(gyr_braw),
        acc_params=_tup(acc_params),
        gyr_params=_tup(gyr_params),
        acc_tc1=_tup(acc_tc1),
        acc_tc2=_tup(acc_tc2),
        gyr_tc1=_tup(gyr_tc1),
        gyr_tc2=_tup(gyr_tc2),
        acc_hyst=_vec3(acc_hyst),
        gyr_hyst=_vec3(gyr_hyst),
        hysteresis_span_c=preset.hysteresis_span_c,
        gyr_g_sens=_tup(g_sens),
        acc_noise_density=preset.acc_noise_density,
        acc_bandwidth_hz=preset.acc_bandwidth_hz,
        gyr_noise_density=preset.gyr_noise_density,
        gyr_bandwidth_hz=preset.gyr_bandwidth_hz,
        acc_quant=preset.acc_quant,
        gyr_quant=preset.gyr_quant,
        acc_rails=(model.acc.rail_low, model.acc.rail_high),
        gyr_rails=(model.gyr.rail_low, model.gyr.rail_high),
        thermal_tau_s=preset.thermal_tau_s,
        temp_noise_c=preset.temp_noise_c,
        temp_quant_c=preset.temp_quant_c,
        t_ref_c=preset.t_ref_c,
        sample_rate_hz=preset.sample_rate_hz,
        seed=int(seed),
        **{name: getattr(preset, name) for name in DRIFT_FIELDS},
    )


def equivalent_triad(
    truth: UnitTruth,
    *,
    acc_sf: tuple[float, float, float],
    acc_braw: tuple[float, float, float],
    gyr_sf: tuple[float, float, float],
    gyr_braw: tuple[float, float, float],
) -> tuple[Array, Array]:
    """The triad parameters that describe ``truth`` when raw data is converted with another
    per-axis conversion (``S_f``, ``b``), e.g. the nominal datasheet one.

    With the true conversion ``F_o = a F_o' + c`` per axis (``a = S_f'/S_f``,
    ``c = g0 (b' - b)/S_f``), Eq. (14) keeps its form exactly::

        F_o + b_a + S_nl F_o^2 = (a + 2 S_nl a c) [F_o' + b' + S_nl' F_o'^2]
        1 + dS' = (1 + dS) / (a (1 + 2 S_nl c))
        b'      = (S_nl c^2 + c + b_a) / (a (1 + 2 S_nl c))
        S_nl'   = S_nl a / (1 + 2 S_nl c)

    and Eq. (15) with ``w_o = a w_o' + c``: ``1 + dS' = (1 + dS)/a``, ``b' = (b_g + c)/a``.
    Misalignment angles are unchanged. Returns ``(acc_params, gyr_params)`` at ``T_ref``.
    """
    p_acc = np.array(truth.acc_params, dtype=np.float64)
    p_gyr = np.array(truth.gyr_params, dtype=np.float64)
    sf_true, b_true = np.array(truth.acc_sf), np.array(truth.acc_braw)
    a = np.asarray(acc_sf, dtype=np.float64) / sf_true
    c = G0 * (np.asarray(acc_braw, dtype=np.float64) - b_true) / sf_true
    b_a, ds, snl = p_acc[3:6], p_acc[6:9], p_acc[9:12]
    denom = a * (1.0 + 2.0 * snl * c)
    acc = p_acc.copy()
    acc[3:6] = (snl * c * c + c + b_a) / denom
    acc[6:9] = (1.0 + ds) / denom - 1.0
    acc[9:12] = snl * a * a / denom
    sfg_true, bg_true = np.array(truth.gyr_sf), np.array(truth.gyr_braw)
    ag = np.asarray(gyr_sf, dtype=np.float64) / sfg_true
    cg = (np.asarray(gyr_braw, dtype=np.float64) - bg_true) / sfg_true
    gyr = p_gyr.copy()
    gyr[6:9] = (p_gyr[6:9] + cg) / ag
    gyr[9:12] = (1.0 + p_gyr[9:12]) / ag - 1.0
    return acc, gyr


def truth_coefficients(
    truth: UnitTruth,
    *,
    unit: str,
    session: str,
    relative_to: Literal["truth", "nominal"] = "truth",
    thermal: bool = True,
    g_sensitivity: bool = False,
) -> pl.DataFrame:
    """The unit's truth as a COEFFICIENTS frame (method ``truth``).

    Parameters
    ----------
    truth
        The unit.
    unit, session
        Ids written into the frame.
    relative_to
        ``"truth"``: per-axis ``S_f_*``/``b_raw_*`` are the true conversion and the triad
        parameters apply to outputs converted with it. ``"nominal"``: per-axis values are the
        sensor model's nominal conversion and the triad parameters are the exactly equivalent
        ones for nominally converted data (:func:`equivalent_triad`).
    thermal
        Also report the temperature coefficients (``<param>_tc1``, ``<param>_tc2``, uom per
        degC and per degC^2) and hysteresis amplitudes (``b_<axis>_hyst``).
    g_sensitivity
        Also report the gyro g-sensitivity matrix (``G_<row><col>``, deg/s per g); set it when the
        session was simulated with g-sensitivity applied.

    Returns
    -------
    polars.DataFrame
        Contract :data:`strapcal.schemas.COEFFICIENTS`; ``se`` null, ``observable`` true,
        ``temp_c`` the reference temperature.
    """
    if relative_to == "truth":
        acc_sf, acc_b = truth.acc_sf, truth.acc_braw
        gyr_sf, gyr_b = truth.gyr_sf, truth.gyr_braw
        p_acc = np.array(truth.acc_params)
        p_gyr = np.array(truth.gyr_params)
    elif relative_to == "nominal":
        model = get_sensor_model(truth.sensor_model)
        acc_sf, acc_b = model.acc.scales, model.acc.offsets
        gyr_sf, gyr_b = model.gyr.scales, model.gyr.offsets
        p_acc, p_gyr = equivalent_triad(
            truth, acc_sf=acc_sf, acc_braw=acc_b, gyr_sf=gyr_sf, gyr_braw=gyr_b
        )
    else:
        raise ValueError(f"relative_to must be 'truth' or 'nominal', got {relative_to!r}")
    rows: list[tuple[str, str, float, str]] = []
    for sensor, sf, b, raw, per in (
        ("acc", acc_sf, acc_b, truth.acc_raw_unit, "g"),
        ("gyr", gyr_sf, gyr_b, truth.gyr_raw_unit, "(deg/s)"),
    ):
        for i, ax in enumerate(AXES):
            rows.append((sensor, f"S_f_{ax}", float(sf[i]), f"{raw}/{per}"))
        for i, ax in enumerate(AXES):
            rows.append((sensor, f"b_raw_{ax}", float(b[i]), raw))
    for name, value in zip(ACC_PARAMS, p_acc, strict=True):
        rows.append(("acc", name, float(value), ACC_UOM[name]))
    for name, value in zip(GYR_PARAMS, p_gyr, strict=True):
        rows.append(("gyr", name, float(value), GYR_UOM[name]))
    if thermal:
        for sensor, names, uoms, tc1, tc2, hyst in (
            ("acc", ACC_PARAMS, ACC_UOM, truth.acc_tc1, truth.acc_tc2, truth.acc_hyst),
            ("gyr", GYR_PARAMS, GYR_UOM, truth.gyr_tc1, truth.gyr_tc2, truth.gyr_hyst),
        ):
            for name, c1, c2 in zip(names, tc1, tc2, strict=True):
                rows.append((sensor, f"{name}_tc1", float(c1), f"{uoms[name]}/degC"))
                rows.append((sensor, f"{name}_tc2", float(c2), f"{uoms[name]}/degC^2"))
            for i, ax in enumerate(AXES):
                rows.append((sensor, f"b_{ax}_hyst", float(hyst[i]), uoms[f"b_{ax}"]))
    if g_sensitivity:
        for k, value in enumerate(truth.gyr_g_sens):
            rows.append(("gyr", f"G_{AXES[k // 3]}{AXES[k % 3]}", float(value), "(deg/s)/g"))
    n = len(rows)
    return pl.DataFrame(
        {
            "unit": [unit] * n,
            "session": [session] * n,
            "sensor": [r[0] for r in rows],
            "method": ["truth"] * n,
            "parameter": [r[1] for r in rows],
            "value": [r[2] for r in rows],
            "se": [None] * n,
            "uom": [r[3] for r in rows],
            "observable": [True] * n,
            "temp_c": [truth.t_ref_c] * n,
        },
        schema=COEFFICIENTS,
    )
