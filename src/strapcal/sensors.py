"""Nominal raw-to-physical conversions of sensor models: shipped ones and sensor-model files.

A session declares its ``sensor_model`` and raw units; before any calibration exists, segment
detection, pose matching and fit starting points use the nominal conversion of that model
(datasheet values). The conversion is affine per axis::

    physical = (raw - offset) / scale

with ``scale`` in raw units per g (accelerometer) or per deg/s (gyro).

Shipped models
--------------
``adxl202_adxrs150``
    The reference paper's unit: ADXL202 duty cycle (0.5 at 0 g, 0.125 per g) and ADXRS150 voltage
    (2.5 V at rest, 12.5 mV per deg/s).
``mpu6050``
    An MPU-class consumer unit in signed 16-bit counts: 16384 LSB/g (+-2 g), 131 LSB/(deg/s)
    (+-250 deg/s).
``consumer_u16``
    A consumer unit in *unsigned* 16-bit counts (0..65535, 32768 at zero input): 414 counts per
    m/s^2 (4060 per g, +-8 g) and 4777 counts per rad/s (83.4 per deg/s, about +-390 deg/s).
``si``
    Data already in m/s^2 and deg/s (e.g. a device's own nominal conversion).
``si_rad``
    Data in m/s^2 and rad/s (PX4 ULog convention).

Rails (the raw outputs where the sensor clips) are finite only where a model declares them: the
counts and volt models above do, the SI models do not.

Sensor-model files
------------------
Any other sensor is described by a YAML file (:func:`load_sensor_model`,
:func:`parse_sensor_model`)::

    schema: 1                          # optional; this strapcal reads schema 1
    name: acme-imu16                   # one word (no spaces or slashes), not a shipped name
    description: ACME IMU, unsigned 16-bit counts   # optional
    acc:
      raw_unit: counts                 # duty_cycle, V, counts, m/s^2 or g
      offset: 32768                    # raw reading at 0 g: a number, or [x, y, z]
      scale: [414.2, 413.1, 415.0]     # raw units per g (or per scale_per); > 0
      scale_per: m/s^2                 # optional: g (default) or m/s^2
      rails: {bits: 16, signed: false} # optional: {bits, signed} or {low, high}; none if omitted
      range_g: 8                       # rated full scale, g
    gyr:
      raw_unit: counts                 # V, counts, deg/s or rad/s
      offset: [32768, 32768, 32768]    # raw reading at rest
      scale: 4777                      # raw units per deg/s (or per scale_per); > 0
      scale_per: rad/s                 # optional: deg/s (default) or rad/s
      rails: {low: 0, high: 65535}
      range_dps: 390                   # rated full scale, deg/s
    temp_range_c: [-40, 85]            # rated operating temperature range, degC
    noise:                             # optional: datasheet noise, SI units (see below)
      acc: {noise_density: 3.9e-3}     # m/s^2/sqrt(Hz)
      gyr: {noise_density: 8.7e-5, random_walk: 2.0e-6}   # rad/s/sqrt(Hz), rad/s^2/sqrt(Hz)

``rails`` with ``bits`` and ``signed`` are ``[-2^(bits-1), 2^(bits-1) - 1]`` (signed) or
``[0, 2^bits - 1]`` (unsigned); explicit ``low``/``high`` must satisfy ``low < high`` and contain
every axis offset. ``noise`` holds the ``acc``/``gyr`` sections of a noise-model file
(:mod:`strapcal.noise.model`: ``noise_density``, ``bias_instability``,
``bias_instability_tau_s``, ``random_walk``, each optional, a number or ``[x, y, z]``, SI units
with the gyro in rad/s), read by the same parser; :attr:`SensorModel.noise` holds them (source
``sensor model``), ``None`` without the section. Every error is one line naming the file and the
field (unknown fields come with the closest allowed name).

A session refers to its model by name (shipped) or by the path of such a file
(:func:`resolve_sensor_model`); the SESSIONS table carries the model's document in
``sensor_model_yaml`` (:func:`dump_sensor_model`), so the model's content is part of every cache
key, and :func:`session_sensor_model` gives a SESSIONS row's model back. ``sensor_model: none``
(:data:`NO_SENSOR_MODEL`) declares no model: a conversion exact from an SI unit, else from the data.
"""

from __future__ import annotations

import difflib
import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import yaml

from strapcal.errors import ConfigError
from strapcal.models import G0
from strapcal.noise.model import NoiseModel, parse_noise_sections, sections_document
from strapcal.yamlsafe import load_document, read_user_file

if TYPE_CHECKING:
    from strapcal.calibration.conversion import Conversion

__all__ = [
    "ACC_UNITS",
    "GYR_UNITS",
    "MODEL_FILE_SUFFIXES",
    "NO_SENSOR_MODEL",
    "SENSOR_MODELS",
    "SENSOR_MODEL_SCHEMA_VERSION",
    "NominalConversion",
    "SensorModel",
    "declared_rails",
    "dump_sensor_model",
    "get_sensor_model",
    "is_model_file",
    "load_sensor_model",
    "nominal_conversion",
    "parse_sensor_model",
    "rails_of_bits",
    "resolve_sensor_model",
    "session_sensor_model",
]

SENSOR_MODEL_SCHEMA_VERSION = 1

#: ``sensor_model`` value of a session that declares no sensor model.
NO_SENSOR_MODEL = "none"

#: Accepted raw units per channel group.
ACC_UNITS = ("duty_cycle", "V", "counts", "m/s^2", "g")
GYR_UNITS = ("V", "counts", "deg/s", "rad/s")

#: File name endings that make a ``sensor_model`` value a path to a sensor-model file.
MODEL_FILE_SUFFIXES = (".yaml", ".yml")

Vec3 = tuple[float, float, float]


def _vec3(value: float | Sequence[float], what: str) -> Vec3:
    if isinstance(value, int | float):
        v = float(value)
        return (v, v, v)
    vals = [float(v) for v in value]
    if len(vals) != 3:
        raise ConfigError(f"{what} must be a number or three numbers, got {vals}")
    return (vals[0], vals[1], vals[2])


@dataclass(frozen=True)
class NominalConversion:
    """Affine nominal conversion of one channel group: ``physical = (raw - offset) / scale``.

    ``scale`` is raw units per g for accelerometers, raw units per deg/s for gyros.
    ``rail_low``/``rail_high`` are the output rails (raw units) where the sensor clips, infinite
    where none are declared.

    The conversion is per axis: :attr:`offsets` and :attr:`scales` give the three values (build a
    per-axis one with :meth:`of`, or pass ``offset_xyz``/``scale_xyz``). ``offset`` and ``scale``
    are the one value of a model that has the same for every axis, and the mean over the axes
    otherwise; code that converts data should use the per-axis values
    (:func:`nominal_conversion`).
    """

    raw_unit: str
    offset: float
    scale: float
    rail_low: float = -math.inf
    rail_high: float = math.inf
    offset_xyz: Vec3 | None = None
    scale_xyz: Vec3 | None = None

    def __post_init__(self) -> None:
        off = _vec3(self.offset if self.offset_xyz is None else self.offset_xyz, "offset")
        sc = _vec3(self.scale if self.scale_xyz is None else self.scale_xyz, "scale")
        if not all(math.isfinite(v) for v in off):
            raise ConfigError(f"offset must be finite, got {off}")
        if not all(math.isfinite(v) and v > 0 for v in sc):
            raise ConfigError(f"scale must be positive and finite, got {sc}")
        low, high = float(self.rail_low), float(self.rail_high)
        if math.isnan(low) or math.isnan(high) or not low < high:
            raise ConfigError(f"rails must satisfy low < high, got ({low}, {high})")
        object.__setattr__(self, "offset_xyz", off)
        object.__setattr__(self, "scale_xyz", sc)
        object.__setattr__(self, "offset", float(np.mean(off)))
        object.__setattr__(self, "scale", float(np.mean(sc)))
        object.__setattr__(self, "rail_low", low)
        object.__setattr__(self, "rail_high", high)

    @classmethod
    def of(
        cls,
        raw_unit: str,
        offset: float | Sequence[float],
        scale: float | Sequence[float],
        rail_low: float = -math.inf,
        rail_high: float = math.inf,
    ) -> NominalConversion:
        """A conversion from one value or three (x, y, z) per quantity."""
        off, sc = _vec3(offset, "offset"), _vec3(scale, "scale")
        return cls(raw_unit, off[0], sc[0], rail_low, rail_high, offset_xyz=off, scale_xyz=sc)

    @property
    def offsets(self) -> Vec3:
        """The offset of each axis (raw units)."""
        assert self.offset_xyz is not None  # set in __post_init__
        return self.offset_xyz

    @property
    def scales(self) -> Vec3:
        """The scale of each axis (raw units per g or per deg/s)."""
        assert self.scale_xyz is not None  # set in __post_init__
        return self.scale_xyz

    @property
    def per_axis(self) -> bool:
        """Whether the axes have different offsets or scales."""
        return len(set(self.offsets)) > 1 or len(set(self.scales)) > 1

    @property
    def rails(self) -> tuple[float, float] | None:
        """``(low, high)`` when the rails are declared (finite), else ``None``."""
        if math.isinf(self.rail_low) and math.isinf(self.rail_high):
            return None
        return (self.rail_low, self.rail_high)

    def to_physical(self, raw: Any) -> Any:
        """Raw to g (accelerometer) or deg/s (gyro): a number for a model with the same values
        on every axis, else per axis (``raw`` of shape ``(..., 3)``)."""
        if not self.per_axis:
            return (raw - self.offset) / self.scale
        return (np.asarray(raw, dtype=np.float64) - np.asarray(self.offsets)) / np.asarray(
            self.scales
        )


@dataclass(frozen=True)
class SensorModel:
    """A sensor combination: nominal conversions of accelerometer and gyro.

    ``acc_range_g`` and ``gyr_range_dps`` are the rated full scale (for nonlinearity in % FS).
    ``temp_range_c`` is the rated operating temperature range. ``source`` says where the model
    came from (``shipped`` or the file), for messages; it is not part of the model's identity.
    ``noise`` is the file's datasheet noise section (:class:`strapcal.noise.model.NoiseModel`,
    every term's source ``sensor model``), ``None`` without one (no shipped model has one).
    """

    name: str
    description: str
    acc: NominalConversion
    gyr: NominalConversion
    acc_range_g: float
    gyr_range_dps: float
    temp_range_c: tuple[float, float]
    source: str = field(default="shipped", compare=False)
    noise: NoiseModel | None = None

    def acc_to_si(self, raw: Any) -> Any:
        """Nominal accelerometer conversion to m/s^2."""
        return self.acc.to_physical(raw) * G0

    def conversion(self, sensor: Literal["acc", "gyr"]) -> NominalConversion:
        """The nominal conversion of ``sensor``."""
        return self.acc if sensor == "acc" else self.gyr


def rails_of_bits(bits: int, *, signed: bool) -> tuple[float, float]:
    """The output range of a ``bits``-bit converter: ``[-2^(b-1), 2^(b-1)-1]`` or ``[0, 2^b-1]``.

    >>> rails_of_bits(16, signed=False)
    (0.0, 65535.0)
    """
    if signed:
        return (-float(2 ** (bits - 1)), float(2 ** (bits - 1) - 1))
    return (0.0, float(2**bits - 1))


_INT16 = rails_of_bits(16, signed=True)
_UINT16 = rails_of_bits(16, signed=False)

SENSOR_MODELS: dict[str, SensorModel] = {
    "adxl202_adxrs150": SensorModel(
        name="adxl202_adxrs150",
        description="ADXL202 (duty cycle) + ADXRS150 (volts), the reference paper's unit",
        acc=NominalConversion("duty_cycle", 0.5, 0.125, 0.0, 1.0),
        gyr=NominalConversion("V", 2.5, 0.0125, 0.25, 4.75),
        acc_range_g=2.0,
        gyr_range_dps=150.0,
        temp_range_c=(-40.0, 85.0),
    ),
    "mpu6050": SensorModel(
        name="mpu6050",
        description="MPU-6050-class consumer IMU in counts (+-2 g, +-250 deg/s)",
        acc=NominalConversion("counts", 0.0, 16384.0, *_INT16),
        gyr=NominalConversion("counts", 0.0, 131.0, *_INT16),
        acc_range_g=2.0,
        gyr_range_dps=250.0,
        temp_range_c=(-40.0, 85.0),
    ),
    "consumer_u16": SensorModel(
        name="consumer_u16",
        description="consumer IMU in unsigned 16-bit counts (414 per m/s^2, 4777 per rad/s)",
        acc=NominalConversion("counts", 32768.0, 414.0 * G0, *_UINT16),
        gyr=NominalConversion("counts", 32768.0, 4777.0 * math.pi / 180.0, *_UINT16),
        acc_range_g=8.0,
        gyr_range_dps=390.0,
        temp_range_c=(-40.0, 85.0),
    ),
    "si": SensorModel(
        name="si",
        description="already in m/s^2 and deg/s",
        acc=NominalConversion("m/s^2", 0.0, G0),
        gyr=NominalConversion("deg/s", 0.0, 1.0),
        acc_range_g=16.0,
        gyr_range_dps=2000.0,
        temp_range_c=(-40.0, 85.0),
    ),
    "si_rad": SensorModel(
        name="si_rad",
        description="already in m/s^2 and rad/s",
        acc=NominalConversion("m/s^2", 0.0, G0),
        gyr=NominalConversion("rad/s", 0.0, math.pi / 180.0),
        acc_range_g=16.0,
        gyr_range_dps=2000.0,
        temp_range_c=(-40.0, 85.0),
    ),
}


def get_sensor_model(name: str) -> SensorModel:
    """The shipped sensor model ``name``; the error suggests close names."""
    try:
        return SENSOR_MODELS[name]
    except KeyError:
        close = difflib.get_close_matches(str(name), list(SENSOR_MODELS), n=3)
        hint = f" (did you mean {', '.join(close)}?)" if close else ""
        raise ConfigError(
            f"unknown sensor model {name!r}{hint}; known: {', '.join(SENSOR_MODELS)}, or give "
            "a sensor-model .yaml file"
        ) from None


def is_model_file(spec: str) -> bool:
    """Whether a ``sensor_model`` value names a sensor-model file (ends in .yaml/.yml)."""
    return isinstance(spec, str) and spec.lower().endswith(MODEL_FILE_SUFFIXES)


# ------------------------------------------------------------------------------ file schema

_TOP_REQUIRED = ("name", "acc", "gyr", "temp_range_c")
_TOP_OPTIONAL = ("schema", "description", "noise")
_GROUP_REQUIRED = {
    "acc": ("raw_unit", "offset", "scale", "range_g"),
    "gyr": ("raw_unit", "offset", "scale", "range_dps"),
}
_GROUP_OPTIONAL = ("scale_per", "rails")
#: Accepted ``scale_per`` units and the factor from "per that unit" to "per g" / "per deg/s".
_SCALE_PER = {
    "acc": {"g": 1.0, "m/s^2": G0},
    "gyr": {"deg/s": 1.0, "rad/s": math.pi / 180.0},
}


def _suggest(value: str, choices: Sequence[str]) -> str:
    close = difflib.get_close_matches(value, list(choices), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


class _Fields:
    """Checks the fields of one mapping of a sensor-model document, naming file and field."""

    def __init__(self, doc: Any, *, source: str, prefix: str = "") -> None:
        self.source, self.prefix = source, prefix
        if not isinstance(doc, dict):
            what = f"field {prefix.rstrip('.')!r}" if prefix else "the document"
            raise ConfigError(
                f"{source}: {what} must be a mapping, got {type(doc).__name__} {doc!r}"
            )
        self.doc = doc

    def name(self, key: str) -> str:
        return f"{self.prefix}{key}"

    def fail(self, key: str, message: str) -> ConfigError:
        return ConfigError(f"{self.source}: field {self.name(key)!r} {message}")

    def keys(self, required: Sequence[str], optional: Sequence[str]) -> None:
        allowed = (*required, *optional)
        for key in self.doc:
            if key not in allowed:
                raise ConfigError(
                    f"{self.source}: unknown field {self.name(str(key))!r}"
                    f"{_suggest(str(key), allowed)}; allowed: {', '.join(allowed)}"
                )
        for key in required:
            if self.doc.get(key) is None:
                raise ConfigError(f"{self.source}: missing field {self.name(key)!r}")

    def number(self, key: str, *, positive: bool = False) -> float:
        value = self.doc[key]
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(key, f"must be a number, got {type(value).__name__} {value!r}")
        if not math.isfinite(value):
            raise self.fail(key, f"must be finite, got {value!r}")
        if positive and not value > 0:
            raise self.fail(key, f"must be positive, got {value!r}")
        return float(value)

    def vector(self, key: str, *, positive: bool = False) -> Vec3:
        value = self.doc[key]
        items = value if isinstance(value, list) else [value]
        if isinstance(value, list) and len(value) != 3:
            raise self.fail(key, f"must be a number or a list of three, got {len(value)} values")
        out = []
        for v in items:
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise self.fail(key, f"must be a finite number or a list of three, got {value!r}")
            if positive and not v > 0:
                raise self.fail(key, f"must be positive (raw units per unit input), got {value!r}")
            out.append(float(v))
        return _vec3(out if isinstance(value, list) else out[0], self.name(key))

    def string(self, key: str, choices: Sequence[str] | None = None) -> str:
        value = self.doc[key]
        if not isinstance(value, str) or not value:
            raise self.fail(
                key, f"must be a non-empty string, got {type(value).__name__} {value!r}"
            )
        if choices is not None and value not in choices:
            raise self.fail(
                key, f"is {value!r}{_suggest(value, choices)}; use one of {', '.join(choices)}"
            )
        return value


def _rails(group: _Fields, offsets: Vec3) -> tuple[float, float]:
    if group.doc.get("rails") is None:
        return (-math.inf, math.inf)
    rails = _Fields(group.doc["rails"], source=group.source, prefix=group.name("rails."))
    if "bits" in rails.doc or "signed" in rails.doc:
        rails.keys(("bits", "signed"), ())
        bits, signed = rails.doc["bits"], rails.doc["signed"]
        if isinstance(bits, bool) or not isinstance(bits, int) or not 1 <= bits <= 64:
            raise rails.fail("bits", f"must be an integer from 1 to 64, got {bits!r}")
        if not isinstance(signed, bool):
            raise rails.fail("signed", f"must be true or false, got {signed!r}")
        low, high = rails_of_bits(bits, signed=signed)
        what = f"{bits}-bit {'signed' if signed else 'unsigned'} rails [{low:g}, {high:g}]"
    else:
        rails.keys(("low", "high"), ())
        low, high = rails.number("low"), rails.number("high")
        if not low < high:
            raise rails.fail("low", f"must be below 'high', got low {low:g} >= high {high:g}")
        what = f"rails [{low:g}, {high:g}]"
    outside = [f"{'xyz'[i]}={o:g}" for i, o in enumerate(offsets) if not low < o < high]
    if outside:
        raise ConfigError(
            f"{group.source}: field {group.name('offset')!r} ({', '.join(outside)}) is not "
            f"inside the {what} of {group.name('rails')!r}; fix the offset or the rails"
        )
    return (low, high)


def _group(doc: _Fields, sensor: Literal["acc", "gyr"]) -> tuple[NominalConversion, float]:
    g = _Fields(doc.doc[sensor], source=doc.source, prefix=f"{sensor}.")
    g.keys(_GROUP_REQUIRED[sensor], _GROUP_OPTIONAL)
    unit = g.string("raw_unit", ACC_UNITS if sensor == "acc" else GYR_UNITS)
    offset = g.vector("offset")
    scale = g.vector("scale", positive=True)
    per = _SCALE_PER[sensor]
    factor = per[g.string("scale_per", tuple(per))] if g.doc.get("scale_per") is not None else 1.0
    scale = _vec3([v * factor for v in scale], "scale")
    low, high = _rails(g, offset)
    range_key = _GROUP_REQUIRED[sensor][-1]
    conv = NominalConversion.of(unit, offset, scale, low, high)
    return conv, g.number(range_key, positive=True)


def parse_sensor_model(text: str | bytes, *, source: str) -> SensorModel:
    """Parse and validate a sensor-model file's document (module docstring).

    Raises
    ------
    ConfigError
        One line naming ``source`` and the field: invalid YAML, missing or unknown field (with
        a close-name suggestion), wrong type, non-positive scale or range, rails with
        ``low >= high`` or not containing an offset, a name that is not an id or is a shipped
        model's name.
    """
    return _parse(text, source=source, shipped_names=False)


def _parse(text: str | bytes, *, source: str, shipped_names: bool) -> SensorModel:
    raw = load_document(text, source=str(source))
    doc = _Fields(raw, source=source)
    doc.keys(_TOP_REQUIRED, _TOP_OPTIONAL)
    schema = doc.doc.get("schema", SENSOR_MODEL_SCHEMA_VERSION)
    if schema != SENSOR_MODEL_SCHEMA_VERSION:
        raise doc.fail(
            "schema", f"is {schema!r}; this strapcal reads schema {SENSOR_MODEL_SCHEMA_VERSION}"
        )
    name = doc.doc["name"]
    if not isinstance(name, str):
        raise doc.fail("name", f"must be a string, got {type(name).__name__} {name!r}")
    if not name or any(c.isspace() or c in "/\\" for c in name):
        raise doc.fail("name", f"{name!r} must be one word (no spaces or slashes)")
    if (name in SENSOR_MODELS and not shipped_names) or name == NO_SENSOR_MODEL:
        raise doc.fail(
            "name", f"{name!r} is reserved (a shipped model or 'none'); give the file its own name"
        )
    description = doc.doc.get("description") or ""
    if not isinstance(description, str):
        raise doc.fail("description", f"must be a string, got {type(description).__name__}")
    acc, acc_range = _group(doc, "acc")
    gyr, gyr_range = _group(doc, "gyr")
    temps = doc.doc["temp_range_c"]
    if (
        not isinstance(temps, list)
        or len(temps) != 2
        or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in temps)
        or not all(math.isfinite(v) for v in temps)
    ):
        raise doc.fail("temp_range_c", f"must be two numbers [low, high] in degC, got {temps!r}")
    if not temps[0] < temps[1]:
        raise doc.fail("temp_range_c", f"must have low < high, got {temps!r}")
    noise = _noise(doc)
    return SensorModel(
        name=name,
        description=description,
        acc=acc,
        gyr=gyr,
        acc_range_g=acc_range,
        gyr_range_dps=gyr_range,
        temp_range_c=(float(temps[0]), float(temps[1])),
        source=source,
        noise=noise,
    )


def _noise(doc: _Fields) -> NoiseModel | None:
    """The ``noise`` section (datasheet values), parsed as a noise-model file's sections."""
    if doc.doc.get("noise") is None:
        return None
    section = _Fields(doc.doc["noise"], source=doc.source, prefix="noise.")
    section.keys((), ("acc", "gyr"))
    acc, gyr = parse_noise_sections(
        section.doc, source=doc.source, prefix="noise.", origin="sensor model"
    )
    return NoiseModel(acc=acc, gyr=gyr)


def load_sensor_model(path: str | Path) -> SensorModel:
    """Read and validate a sensor-model file (:func:`parse_sensor_model`)."""
    data = read_user_file(path, what="sensor-model file")
    return parse_sensor_model(data, source=str(Path(path)))


def resolve_sensor_model(spec: str, *, base: Path | None = None) -> SensorModel:
    """The sensor model ``spec`` names: a shipped model, or a .yaml/.yml file (relative paths
    are taken relative to ``base``, default the working folder).

    Raises
    ------
    ConfigError
        ``none`` (which declares no model), an unknown name (with close names), or an invalid
        or missing file.
    """
    if spec == NO_SENSOR_MODEL:
        raise ConfigError(
            f"sensor model {spec!r} declares no model; give a shipped name "
            f"({', '.join(SENSOR_MODELS)}) or a sensor-model .yaml file"
        )
    if is_model_file(spec):
        path = Path(spec)
        if base is not None and not path.is_absolute():
            path = base / path
        return load_sensor_model(path)
    return get_sensor_model(spec)


def _num(v: float) -> float | int:
    return int(v) if float(v).is_integer() and abs(v) < 2**53 else v


def _dump_group(conv: NominalConversion, range_key: str, full_scale: float) -> dict[str, Any]:
    def val(v: Vec3) -> Any:
        return _num(v[0]) if len(set(v)) == 1 else [_num(x) for x in v]

    out: dict[str, Any] = {
        "raw_unit": conv.raw_unit,
        "offset": val(conv.offsets),
        "scale": val(conv.scales),
    }
    if conv.rails is not None:
        out["rails"] = {"low": _num(conv.rail_low), "high": _num(conv.rail_high)}
    out[range_key] = _num(full_scale)
    return out


def dump_sensor_model(model: SensorModel) -> str:
    """The canonical sensor-model document of ``model`` (scales per g and per deg/s, explicit
    rails); :func:`parse_sensor_model` reads it back to an equal model, shipped ones included."""
    doc = {
        "schema": SENSOR_MODEL_SCHEMA_VERSION,
        "name": model.name,
        "description": model.description,
        "acc": _dump_group(model.acc, "range_g", model.acc_range_g),
        "gyr": _dump_group(model.gyr, "range_dps", model.gyr_range_dps),
        "temp_range_c": [_num(v) for v in model.temp_range_c],
    }
    if model.noise is not None and not model.noise.empty:
        doc["noise"] = sections_document(model.noise)
    return yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)


@functools.lru_cache(maxsize=256)
def _parse_document(text: str, source: str) -> SensorModel:
    """A sensor-model document carried in a table (shipped models' documents included)."""
    model = _parse(text, source=source, shipped_names=True)
    shipped = SENSOR_MODELS.get(model.name)
    return shipped if shipped == model else model


def session_sensor_model(row: Mapping[str, Any]) -> SensorModel | None:
    """The sensor model of a SESSIONS row.

    ``sensor_model_yaml`` (the model document) when present, else the shipped model named by
    ``sensor_model``; ``None`` when the session declares no model (``none`` or a free label):
    the conversion is then exact from an SI unit, else from the data.
    """
    text = row.get("sensor_model_yaml")
    if text:
        where = f"sessions[{row.get('unit')}/{row.get('session')}].sensor_model_yaml"
        return _parse_document(str(text), where)
    return SENSOR_MODELS.get(str(row.get("sensor_model") or ""))


def declared_rails(model: SensorModel | None) -> dict[str, tuple[float, float]]:
    """``{"acc": (low, high), "gyr": ...}`` for the channel groups whose rails ``model``
    declares (none for ``None`` or SI models)."""
    if model is None:
        return {}
    out: dict[str, tuple[float, float]] = {}
    for group, conv in (("acc", model.acc), ("gyr", model.gyr)):
        if conv.rails is not None:
            out[group] = conv.rails
    return out


def nominal_conversion(model: SensorModel, sensor: Literal["acc", "gyr"]) -> Conversion:
    """The nominal (datasheet) per-axis conversion of ``model`` for ``sensor``
    (source ``nominal <name>``)."""
    from strapcal.calibration.conversion import Conversion

    conv = model.conversion(sensor)
    return Conversion.of(
        sensor,
        offset=conv.offsets,
        scale=conv.scales,
        raw_unit=conv.raw_unit,
        source=f"nominal {model.name}",
    )
