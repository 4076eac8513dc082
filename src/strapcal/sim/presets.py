"""Simulator presets: distributions of sensor units from which truths are drawn.

A :class:`Preset` holds the mean and standard deviation of every true coefficient of a unit
(per-axis raw conversion, the accelerometer and gyro triad parameters of :mod:`strapcal.models`,
their temperature coefficients and heating/cooling hysteresis, the gyro g-sensitivity), and the
fixed properties of the sensor type (noise densities and bandwidths, quantisation, output rails,
thermal time constant, temperature-channel noise). :func:`strapcal.sim.draw_unit` draws one unit.

Shipped presets
---------------
``paper``
    The reference paper's unit (ADXL202 duty cycle, ADXRS150 volts; sensor model
    ``adxl202_adxrs150``), drawn around the paper's Tables 1-4. Means of the per-axis ``S_f`` and
    ``b`` are Tables 1 and 3; triad angles, biases and scales are Tables 2 and 4, read as radians,
    m/s^2 and deg/s. Two values of Table 2 are not plausible for this sensor and are replaced:

    * the z scale perturbation ``-0.0789`` (an 8 % scale error left after the per-axis fit of
      Table 1, which already absorbs the scale) is replaced by mean 0 with the same spread as x
      and y (0.3 %);
    * the nonlinearity terms ``(-0.0037, -0.0165, -0.1545)`` taken literally in the s^2/m of
      :mod:`strapcal.models` would be 1.5 g of error at 1 g for z (the sensor would read nonsense).
      Their signs and ratios are kept, scaled so that the largest (z) equals the datasheet's
      0.2 % FS nonlinearity: with a quadratic ``S_nl F^2`` over the +-2 g range the deviation from
      the best straight line is about ``S_nl F_FS^2 / 2``, so ``|S_nl| = 2 * 0.002 / F_FS`` =
      2.04e-4 s^2/m with ``F_FS = 2 g``; means are ``(-4.9e-6, -2.2e-5, -2.04e-4)`` s^2/m.

    Noise: ADXL202 200 ug/sqrt(Hz) with its 50 Hz output filter, ADXRS150 0.05 deg/s/sqrt(Hz)
    at 40 Hz; 16-bit acquisition (the paper's Dspace card) over 0..1 duty cycle and 0..5 V.
    Gyro g-sensitivity about 0.2 deg/s/g (paper section 2.1) is drawn; it is applied only when
    :attr:`strapcal.sim.SimOptions.g_sensitivity` is set.
``consumer_mems``
    An MPU-6050-class unit in counts (sensor model ``mpu6050``: 16384 LSB/g, 131 LSB/(deg/s)),
    1-count quantisation and 16-bit rails, 400 ug/sqrt(Hz) and 0.005 deg/s/sqrt(Hz) at 44/42 Hz,
    datasheet-sized zero-offsets, sensitivity tolerances and temperature drifts.
``unsigned16``
    A consumer unit in unsigned 16-bit counts (sensor model ``consumer_u16``: 0..65535 rails,
    32768 at zero input, 414 counts per m/s^2 = 4060 per g and 4777 counts per rad/s = 83.4 per
    deg/s). Per axis the offsets spread by 200 counts around 32768 and the scales by 1 %; the
    accelerometer axes are misaligned by 1.5, -2.0 and 2.5 deg (``theta_yz``, ``theta_xy``,
    ``theta_zx``) and the gyro triad is that of the accelerometer rotated by ``(2.0, -3.0, 2.5)``
    deg (about x, y, z), plus 0.15 deg of its own non-orthogonality (see :data:`UNSIGNED16`).
    Consumer MEMS noise (400 ug/sqrt(Hz), 0.005 deg/s/sqrt(Hz) at 40 Hz), 1-count quantisation,
    100 Hz.
``tactical``
    A small-error unit in SI units (sensor model ``si``: m/s^2 and deg/s), 50 ug/sqrt(Hz) and
    0.002 deg/s/sqrt(Hz) at 100 Hz, no quantisation and no rails.

Temperature model (all presets): every triad parameter ``p`` varies as
``p(T) = p + c1 (T - T_ref) + c2 (T - T_ref)^2`` with ``T_ref = 25 C`` and, for the biases, a
heating-versus-cooling hysteresis offset ``h * s(t)`` where ``s`` is a play operator in
``[-1, 1]`` that moves by ``dT / hysteresis_span_c`` and keeps its value on plateaus.

Long-correlation noise (all presets: off): for each sensor a bias instability ``B`` with a
correlation time ``T`` (``*_bias_instability``, ``*_bias_instability_tau_s``) and a random walk
``K`` (``*_random_walk``), added per axis to the white band-limited noise (see
:mod:`strapcal.sim.session`). ``K`` follows IEEE Std 952/1554: the Allan deviation on its +1/2
slope is ``K sqrt(tau / 3)`` (acc: m/s^2/sqrt(s), rate random walk of the gyro:
deg/s/sqrt(s)). ``B`` is the level of the Allan deviation floor itself (m/s^2, deg/s), i.e.
``sigma_min``; the IEEE bias-instability coefficient that
:func:`strapcal.report.noise.allan_deviation` reads off a curve is ``sigma_min / 0.664``, so a
preset ``B`` is reported as about ``B / 0.664``. The floor is modelled by three first-order
Gauss-Markov processes at ``T / 10``, ``T`` and ``10 T``; their Allan deviation is within 10 % of
``B`` for ``0.1 T <= tau <= 35 T`` and within 20 % for ``0.065 T <= tau <= 50 T``.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import asdict, dataclass, fields
from typing import Any

from strapcal.errors import ConfigError
from strapcal.models import G0

__all__ = [
    "DRIFT_FIELDS",
    "PRESETS",
    "UNSIGNED16",
    "DriftNoise",
    "Preset",
    "check_drift_fields",
    "get_preset",
    "preset_names",
]

Vec3 = tuple[float, float, float]
Vec12 = tuple[float, ...]


@dataclass(frozen=True, kw_only=True)
class DriftNoise:
    """Long-correlation noise of both sensors (module docstring), shared by :class:`Preset` and
    :class:`strapcal.sim.UnitTruth`; all zero (the default): none."""

    acc_bias_instability: float = 0.0
    acc_bias_instability_tau_s: float = 100.0
    acc_random_walk: float = 0.0
    gyr_bias_instability: float = 0.0
    gyr_bias_instability_tau_s: float = 100.0
    gyr_random_walk: float = 0.0

    @property
    def drift(self) -> bool:
        """Whether any bias instability or random walk is non-zero."""
        return any(
            v != 0.0
            for v in (
                self.acc_bias_instability,
                self.acc_random_walk,
                self.gyr_bias_instability,
                self.gyr_random_walk,
            )
        )


_DRIFT_UNITS = {
    "acc_bias_instability": ("m/s^2", False),
    "acc_bias_instability_tau_s": ("s", True),
    "acc_random_walk": ("m/s^2/sqrt(s)", False),
    "gyr_bias_instability": ("deg/s", False),
    "gyr_bias_instability_tau_s": ("s", True),
    "gyr_random_walk": ("deg/s/sqrt(s)", False),
}

#: The :class:`DriftNoise` fields: name -> (default, unit, strictly positive).
DRIFT_FIELDS: dict[str, tuple[float, str, bool]] = {
    f.name: (float(f.default), *_DRIFT_UNITS[f.name])  # type: ignore[arg-type]
    for f in fields(DriftNoise)
}


def check_drift_fields(where: str, obj: object) -> None:
    """Raise :class:`ConfigError` naming the first invalid :data:`DRIFT_FIELDS` value of ``obj``.

    ``where`` names the owner in the message (e.g. ``preset 'paper'``).
    """
    for name, (_, unit, positive) in DRIFT_FIELDS.items():
        value = getattr(obj, name)
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        ok = ok and math.isfinite(value) and (value > 0 if positive else value >= 0)
        if not ok:
            need = "> 0" if positive else ">= 0"
            raise ConfigError(
                f"{where}: {name} must be a finite number {need} (in {unit}), got {value!r}"
            )


@dataclass(frozen=True)
class Preset(DriftNoise):
    """Distribution of simulated units (means ``*_mean`` and standard deviations ``*_sd``).

    Attributes
    ----------
    name, description
        Identification.
    sensor_model
        Name in :data:`strapcal.sensors.SENSOR_MODELS`; gives raw units and rails.
    acc_sf_mean, acc_sf_sd, acc_braw_mean, acc_braw_sd
        Per-axis accelerometer conversion (Eq. 9-10): ``S_f`` in raw units per g, ``b`` raw.
    gyr_sf_mean, gyr_sf_sd, gyr_braw_mean, gyr_braw_sd
        Per-axis gyro conversion (Eq. 16-17): ``S_f`` in raw units per deg/s, ``b`` raw.
    acc_triad_mean, acc_triad_sd
        The 12 accelerometer triad parameters in :data:`strapcal.models.ACC_PARAMS` order.
    gyr_triad_mean, gyr_triad_sd
        The 12 gyro triad parameters in :data:`strapcal.models.GYR_PARAMS` order.
    acc_tc1_sd, acc_tc2_sd, gyr_tc1_sd, gyr_tc2_sd
        Spread (mean 0) of the linear and quadratic temperature coefficients of each triad
        parameter (12 each; unit of the parameter per degC and per degC^2).
    acc_hyst_sd, gyr_hyst_sd
        Spread of the bias hysteresis amplitude (m/s^2, deg/s).
    hysteresis_span_c
        Temperature change that fully reverses the hysteresis state.
    gyr_g_sens_sd
        Spread of each entry of the gyro g-sensitivity matrix, deg/s per g.
    acc_noise_density, acc_bandwidth_hz
        White noise density of each accelerometer axis (m/s^2/sqrt(Hz)) and its low-pass bandwidth.
    gyr_noise_density, gyr_bandwidth_hz
        Same for the gyros (deg/s/sqrt(Hz)).
    acc_quant, gyr_quant
        Quantisation step of the raw outputs (raw units; 0 for none).
    thermal_tau_s
        First-order thermal time constant of the unit against the chamber/ambient air.
    temp_noise_c, temp_quant_c
        Noise (standard deviation) and quantisation of the temperature channel.
    t_ref_c
        Reference temperature of the temperature polynomials.
    sample_rate_hz
        Default sample rate of simulated sessions.
    acc_bias_instability, acc_bias_instability_tau_s, acc_random_walk
        Accelerometer long-correlation noise (module docstring): Allan deviation floor ``B``
        (m/s^2), its correlation time ``T`` (s) and the random walk ``K`` (m/s^2/sqrt(s)).
        0 (the default) for none.
    gyr_bias_instability, gyr_bias_instability_tau_s, gyr_random_walk
        Same for the gyros (deg/s, s, deg/s/sqrt(s)).
    """

    name: str
    description: str
    sensor_model: str
    acc_sf_mean: Vec3
    acc_sf_sd: Vec3
    acc_braw_mean: Vec3
    acc_braw_sd: Vec3
    gyr_sf_mean: Vec3
    gyr_sf_sd: Vec3
    gyr_braw_mean: Vec3
    gyr_braw_sd: Vec3
    acc_triad_mean: Vec12
    acc_triad_sd: Vec12
    gyr_triad_mean: Vec12
    gyr_triad_sd: Vec12
    acc_tc1_sd: Vec12
    acc_tc2_sd: Vec12
    gyr_tc1_sd: Vec12
    gyr_tc2_sd: Vec12
    acc_hyst_sd: float
    gyr_hyst_sd: float
    hysteresis_span_c: float
    gyr_g_sens_sd: float
    acc_noise_density: float
    acc_bandwidth_hz: float
    gyr_noise_density: float
    gyr_bandwidth_hz: float
    acc_quant: float
    gyr_quant: float
    thermal_tau_s: float = 120.0
    temp_noise_c: float = 0.05
    temp_quant_c: float = 0.01
    t_ref_c: float = 25.0
    sample_rate_hz: float = 200.0

    def __post_init__(self) -> None:
        check_drift_fields(f"preset {self.name!r}", self)

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form (lists for tuples), used for truth files and cache keys."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


def _acc_tc(bias: float, scale: float, snl: float = 0.0, angle: float = 0.0) -> Vec12:
    return (angle,) * 3 + (bias,) * 3 + (scale,) * 3 + (snl,) * 3


def _gyr_tc(bias: float, scale: float, angle: float = 0.0) -> Vec12:
    return (angle,) * 6 + (bias,) * 3 + (scale,) * 3


_UG = 1e-6 * G0  # one micro-g in m/s^2

# 0.2 % FS nonlinearity of the ADXL202 (+-2 g) as a quadratic term (see module docstring).
_SNL_FS = 2.0 * 0.002 / (2.0 * G0)
_PAPER_SNL = (-0.0037, -0.0165, -0.1545)
_PAPER_SNL_SCALED = tuple(v / 0.1545 * _SNL_FS for v in _PAPER_SNL)

PAPER = Preset(
    name="paper",
    description="ADXL202 + ADXRS150 unit of the reference paper, drawn around its Tables 1-4",
    sensor_model="adxl202_adxrs150",
    acc_sf_mean=(0.12482, 0.12185, 0.12858),  # Table 1, duty cycle per g
    acc_sf_sd=(0.002, 0.002, 0.002),
    acc_braw_mean=(0.47500, 0.47670, 0.50729),  # Table 1, duty cycle
    acc_braw_sd=(0.005, 0.005, 0.005),
    gyr_sf_mean=(0.01269, 0.01245, 0.01263),  # Table 3, V per deg/s
    gyr_sf_sd=(0.0002, 0.0002, 0.0002),
    gyr_braw_mean=(2.256, 2.188, 2.389),  # Table 3, V
    gyr_braw_sd=(0.05, 0.05, 0.05),
    # Table 2: theta_yz, theta_xy, theta_zx (rad), b (m/s^2), dS, S_nl (scaled, see docstring)
    acc_triad_mean=(-0.0201, 0.0941, -0.0199, -0.0350, 0.3976, 0.7783, -0.0032, 0.0003, 0.0)
    + _PAPER_SNL_SCALED,
    acc_triad_sd=(0.003,) * 3 + (0.05,) * 3 + (0.003,) * 3 + (2e-5,) * 3,
    # Table 4: phi_xz, phi_yz, phi_zy, phi_xy, phi_yx, phi_zx (rad), b (deg/s), dS
    gyr_triad_mean=(-0.0294, 0.0369, 0.0252, 0.0174, 0.0398, 0.0117)
    + (0.3658, 1.3338, 3.4827)
    + (0.0107, 0.0078, 0.0300),
    gyr_triad_sd=(0.003,) * 6 + (0.3,) * 3 + (0.003,) * 3,
    # ADXL202: 0 g drift ~ 2 mg/C max, sensitivity +-0.5 % over the range (paper section 2.1)
    acc_tc1_sd=_acc_tc(bias=0.5e-3 * G0, scale=1e-4),
    acc_tc2_sd=_acc_tc(bias=1e-5 * G0, scale=2e-6),
    # ADXRS150: null drift (5 mV over the range ~ 0.4 deg/s), scale drift
    gyr_tc1_sd=_gyr_tc(bias=0.01, scale=5e-5),
    gyr_tc2_sd=_gyr_tc(bias=2e-4, scale=1e-6),
    acc_hyst_sd=0.01,
    gyr_hyst_sd=0.02,
    hysteresis_span_c=10.0,
    gyr_g_sens_sd=0.2 / 3**0.5,
    acc_noise_density=200.0 * _UG,
    acc_bandwidth_hz=50.0,
    gyr_noise_density=0.05,
    gyr_bandwidth_hz=40.0,
    acc_quant=1.0 / 65536.0,
    gyr_quant=5.0 / 65536.0,
    thermal_tau_s=120.0,
    temp_noise_c=0.05,
    temp_quant_c=0.01,
)

CONSUMER_MEMS = Preset(
    name="consumer_mems",
    description="MPU-6050-class consumer IMU in counts (+-2 g, +-250 deg/s)",
    sensor_model="mpu6050",
    acc_sf_mean=(16384.0, 16384.0, 16384.0),  # LSB/g, +-3 % sensitivity tolerance
    acc_sf_sd=(160.0, 160.0, 160.0),
    acc_braw_mean=(0.0, 0.0, 0.0),  # zero-g offset +-80 mg (x, y), +-150 mg (z)
    acc_braw_sd=(650.0, 650.0, 1200.0),
    gyr_sf_mean=(131.0, 131.0, 131.0),  # LSB/(deg/s), +-3 %
    gyr_sf_sd=(1.3, 1.3, 1.3),
    gyr_braw_mean=(0.0, 0.0, 0.0),  # zero-rate offset +-20 deg/s
    gyr_braw_sd=(650.0, 650.0, 650.0),
    acc_triad_mean=(0.0,) * 12,
    acc_triad_sd=(0.005,) * 3 + (0.05,) * 3 + (0.005,) * 3 + (4e-5,) * 3,
    gyr_triad_mean=(0.0,) * 12,
    gyr_triad_sd=(0.005,) * 6 + (0.3,) * 3 + (0.005,) * 3,
    acc_tc1_sd=_acc_tc(bias=0.4e-3 * G0, scale=2e-4, angle=1e-5),
    acc_tc2_sd=_acc_tc(bias=8e-6 * G0, scale=2e-6),
    gyr_tc1_sd=_gyr_tc(bias=0.03, scale=1.6e-4, angle=1e-5),
    gyr_tc2_sd=_gyr_tc(bias=5e-4, scale=2e-6),
    acc_hyst_sd=0.01,
    gyr_hyst_sd=0.05,
    hysteresis_span_c=10.0,
    gyr_g_sens_sd=0.05,
    acc_noise_density=400.0 * _UG,
    acc_bandwidth_hz=44.0,
    gyr_noise_density=0.005,
    gyr_bandwidth_hz=42.0,
    acc_quant=1.0,
    gyr_quant=1.0,
    thermal_tau_s=90.0,
    temp_noise_c=0.05,
    temp_quant_c=1.0 / 340.0,
)

_DEG = math.pi / 180.0


def _rotated_gyro_angles(acc_angles: Vec3, rotation_deg: Vec3) -> Vec12:
    """The six gyro angles (:data:`strapcal.models.GYR_PARAMS` order) of a gyro triad that is the
    accelerometer triad (angles ``theta_yz, theta_xy, theta_zx``, rad) rotated by the small
    rotation vector ``rotation_deg`` (about x, y, z): to first order
    ``M_g = M_a + [r]_x`` (Eq. 6 and 7), i.e. ``phi_xz = theta_yz + r_z``, ``phi_yz = r_z``,
    ``phi_zy = r_y``, ``phi_xy = -theta_xy - r_y``, ``phi_yx = theta_zx + r_x``,
    ``phi_zx = r_x``."""
    t_yz, t_xy, t_zx = acc_angles
    r_x, r_y, r_z = (v * _DEG for v in rotation_deg)
    return (t_yz + r_z, r_z, r_y, -t_xy - r_y, t_zx + r_x, r_x)


_U16_ACC_ANGLES: Vec3 = (1.5 * _DEG, -2.0 * _DEG, 2.5 * _DEG)
_U16_GYRO_ROTATION_DEG: Vec3 = (2.0, -3.0, 2.5)

UNSIGNED16 = Preset(
    name="unsigned16",
    description="consumer IMU in unsigned 16-bit counts (offset 32768, 414/(m/s^2), 4777/(rad/s))",
    sensor_model="consumer_u16",
    acc_sf_mean=(414.0 * G0,) * 3,  # counts per g: 414 counts per m/s^2
    acc_sf_sd=(0.01 * 414.0 * G0,) * 3,  # 1 % sensitivity spread
    acc_braw_mean=(32768.0,) * 3,  # counts at 0 g
    acc_braw_sd=(200.0,) * 3,  # some hundred counts (about 50 mg)
    gyr_sf_mean=(4777.0 * _DEG,) * 3,  # counts per deg/s: 4777 counts per rad/s
    gyr_sf_sd=(0.01 * 4777.0 * _DEG,) * 3,
    gyr_braw_mean=(32768.0,) * 3,  # counts at rest
    gyr_braw_sd=(200.0,) * 3,  # about 2.4 deg/s
    acc_triad_mean=_U16_ACC_ANGLES + (0.0,) * 9,
    acc_triad_sd=(0.15 * _DEG,) * 3 + (0.05,) * 3 + (0.005,) * 3 + (4e-5,) * 3,
    gyr_triad_mean=_rotated_gyro_angles(_U16_ACC_ANGLES, _U16_GYRO_ROTATION_DEG) + (0.0,) * 6,
    gyr_triad_sd=(0.15 * _DEG,) * 6 + (0.3,) * 3 + (0.005,) * 3,
    acc_tc1_sd=_acc_tc(bias=0.4e-3 * G0, scale=2e-4, angle=1e-5),
    acc_tc2_sd=_acc_tc(bias=8e-6 * G0, scale=2e-6),
    gyr_tc1_sd=_gyr_tc(bias=0.03, scale=1.6e-4, angle=1e-5),
    gyr_tc2_sd=_gyr_tc(bias=5e-4, scale=2e-6),
    acc_hyst_sd=0.01,
    gyr_hyst_sd=0.05,
    hysteresis_span_c=10.0,
    gyr_g_sens_sd=0.05,
    acc_noise_density=400.0 * _UG,
    acc_bandwidth_hz=40.0,
    gyr_noise_density=0.005,
    gyr_bandwidth_hz=40.0,
    acc_quant=1.0,
    gyr_quant=1.0,
    thermal_tau_s=90.0,
    temp_noise_c=0.05,
    temp_quant_c=0.01,
    sample_rate_hz=100.0,
)

TACTICAL = Preset(
    name="tactical",
    description="tactical-grade unit with small errors, data in m/s^2 and deg/s",
    sensor_model="si",
    acc_sf_mean=(G0, G0, G0),  # (m/s^2) per g
    acc_sf_sd=(G0 * 1e-4,) * 3,
    acc_braw_mean=(0.0, 0.0, 0.0),
    acc_braw_sd=(5e-3, 5e-3, 5e-3),
    gyr_sf_mean=(1.0, 1.0, 1.0),  # (deg/s) per deg/s
    gyr_sf_sd=(1e-4, 1e-4, 1e-4),
    gyr_braw_mean=(0.0, 0.0, 0.0),
    gyr_braw_sd=(0.01, 0.01, 0.01),
    acc_triad_mean=(0.0,) * 12,
    acc_triad_sd=(1e-4,) * 3 + (1e-3,) * 3 + (1e-4,) * 3 + (1e-6,) * 3,
    gyr_triad_mean=(0.0,) * 12,
    gyr_triad_sd=(1e-4,) * 6 + (5e-3,) * 3 + (1e-4,) * 3,
    acc_tc1_sd=_acc_tc(bias=1e-4, scale=5e-6),
    acc_tc2_sd=_acc_tc(bias=2e-6, scale=1e-7),
    gyr_tc1_sd=_gyr_tc(bias=1e-3, scale=5e-6),
    gyr_tc2_sd=_gyr_tc(bias=2e-5, scale=1e-7),
    acc_hyst_sd=1e-4,
    gyr_hyst_sd=1e-3,
    hysteresis_span_c=10.0,
    gyr_g_sens_sd=0.001,
    acc_noise_density=50.0 * _UG,
    acc_bandwidth_hz=100.0,
    gyr_noise_density=0.002,
    gyr_bandwidth_hz=100.0,
    acc_quant=0.0,
    gyr_quant=0.0,
    thermal_tau_s=300.0,
    temp_noise_c=0.01,
    temp_quant_c=0.0,
    sample_rate_hz=400.0,
)

PRESETS: dict[str, Preset] = {p.name: p for p in (PAPER, CONSUMER_MEMS, UNSIGNED16, TACTICAL)}


def preset_names() -> list[str]:
    """Names of the shipped presets, sorted."""
    return sorted(PRESETS)


def get_preset(name: str) -> Preset:
    """The shipped preset ``name``.

    Raises
    ------
    ConfigError
        Unknown name, with the closest names.

    Examples
    --------
    >>> get_preset("paper").sensor_model
    'adxl202_adxrs150'
    """
    try:
        return PRESETS[name]
    except KeyError:
        close = difflib.get_close_matches(str(name), list(PRESETS), n=3)
        hint = f" (did you mean {', '.join(close)}?)" if close else ""
        raise ConfigError(
            f"unknown simulator preset {name!r}{hint}; known: {', '.join(preset_names())}"
        ) from None
