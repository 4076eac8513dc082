"""The noise model of a unit: white noise density, bias instability and random walk, in SI units.

A noise-model file (``strapcal noise -o noise.yaml`` writes one; :func:`load_noise_model` reads
it)::

    noise_model: 1
    description: measured by strapcal noise (optional, free text)
    acc:
      noise_density: 1.2e-3            # N, m/s^2/sqrt(Hz)     (= m/s^2 * sqrt(s))
      bias_instability: 2.0e-4         # B, m/s^2 (IEEE: the Allan floor is 0.664 B)
      bias_instability_tau_s: 30       # averaging time of the Allan minimum, s
      random_walk: 3.0e-5              # K, m/s^3/sqrt(Hz)     (= m/s^2/sqrt(s))
    gyr:
      noise_density: [8.7e-5, 9.1e-5, 8.9e-5]   # per axis [x, y, z], rad/s/sqrt(Hz)
      bias_instability: 1.0e-5         # rad/s
      bias_instability_tau_s: 50       # s
      random_walk: 2.0e-6              # rad/s^2/sqrt(Hz)      (= rad/s/sqrt(s))
      se: {noise_density: 2.0e-7}      # optional: standard errors of the terms above

These are the units Kalibr and ROS use (the gyro in rad/s, not deg/s): ``noise_density`` is the
continuous-time white-noise density (the Allan deviation at 1 s on its -1/2 slope,
``sigma(tau) = N / sqrt(tau)``, Kalibr's ``*_noise_density``), ``random_walk`` the density of the
bias's random walk (``sigma(tau) = K sqrt(tau / 3)`` on the +1/2 slope, Kalibr's
``*_random_walk``), ``bias_instability`` the IEEE Std 952 bias-instability coefficient (the flat
Allan floor is ``0.664 B``, as :func:`strapcal.noise.terms.fit_noise_terms` fits it) and
``bias_instability_tau_s`` the averaging time of the Allan minimum.

Rules
-----
- Every term is optional, and so are ``acc`` and ``gyr``; a term that is not given is "not
  given" (:meth:`SensorNoise.source`), never zero. ``bias_instability_tau_s`` needs
  ``bias_instability``.
- A term is a number for the triad or a list of three ``[x, y, z]``. The triad value of a
  per-axis term (:attr:`SensorNoise.noise_density` etc., what Kalibr gets) is the quadratic mean
  of the three axes (their geometric mean for ``bias_instability_tau_s``); the three values are
  kept (:meth:`SensorNoise.axes`) and written back as a list.
- ``se`` (optional) maps term names to the standard error of that term, a number or three; a
  measured model (:func:`noise_model_from_terms`) carries them.
- Values are finite and not negative (``bias_instability_tau_s`` positive) and within a
  physical range for the sensor (:data:`MAX_VALUE`: a gyro density of 0.3 is deg/sqrt(h), not
  rad/s/sqrt(Hz)).

The same ``acc``/``gyr`` sections, without ``noise_model``, form the ``noise:`` section of a
sensor-model file (datasheet values; :mod:`strapcal.sensors`), parsed by the same
:func:`parse_noise_sections`. Every error is one :class:`~strapcal.errors.ConfigError` line that
names the file and the field and says what would fix it (unknown keys come with the closest
allowed name). This module imports only the standard library, PyYAML and
:mod:`strapcal.yamlsafe`, so the sensor-model reader can use it.
"""

from __future__ import annotations

import contextlib
import difflib
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

import yaml

from strapcal.errors import ConfigError, FitError
from strapcal.yamlsafe import load_document, read_user_file

__all__ = [
    "MAX_VALUE",
    "NOISE_MODEL_VERSION",
    "SENSORS",
    "TERMS",
    "UNITS",
    "NoiseModel",
    "SensorNoise",
    "dump_noise_model",
    "load_noise_model",
    "noise_model_from_terms",
    "parse_noise_model",
    "parse_noise_sections",
    "sections_document",
]

NOISE_MODEL_VERSION = 1

Sensor = Literal["acc", "gyr"]
Vec3 = tuple[float, float, float]
SENSORS: tuple[Sensor, ...] = ("acc", "gyr")

#: The terms of one sensor, in file order.
TERMS = ("noise_density", "bias_instability", "bias_instability_tau_s", "random_walk")

#: The SI unit of each term per sensor (also written as comments by :func:`dump_noise_model`).
UNITS: dict[Sensor, dict[str, str]] = {
    "acc": {
        "noise_density": "m/s^2/sqrt(Hz)",
        "bias_instability": "m/s^2",
        "bias_instability_tau_s": "s",
        "random_walk": "m/s^3/sqrt(Hz)",
    },
    "gyr": {
        "noise_density": "rad/s/sqrt(Hz)",
        "bias_instability": "rad/s",
        "bias_instability_tau_s": "s",
        "random_walk": "rad/s^2/sqrt(Hz)",
    },
}

#: Largest accepted value of each term: 10 to 100 times the worst consumer MEMS part, so a value
#: beyond it is a unit mistake (mg, ug, deg/s or deg/sqrt(h) instead of SI), not a sensor.
MAX_VALUE: dict[Sensor, dict[str, float]] = {
    "acc": {
        "noise_density": 1.0,
        "bias_instability": 1.0,
        "bias_instability_tau_s": 1.0e6,
        "random_walk": 1.0,
    },
    "gyr": {
        "noise_density": 0.05,
        "bias_instability": 0.1,
        "bias_instability_tau_s": 1.0e6,
        "random_walk": 0.05,
    },
}

#: Where a term of a :class:`SensorNoise` came from.
SOURCES = ("file", "sensor model", "measured", "not given")

#: Kalibr's key of each (sensor, term), and back (a Kalibr name in a noise file gets a hint).
KALIBR_KEYS: dict[tuple[Sensor, str], str] = {
    ("acc", "noise_density"): "accelerometer_noise_density",
    ("acc", "random_walk"): "accelerometer_random_walk",
    ("gyr", "noise_density"): "gyroscope_noise_density",
    ("gyr", "random_walk"): "gyroscope_random_walk",
}
_FROM_KALIBR = {v: k for k, v in KALIBR_KEYS.items()}

_TOP_KEYS = ("noise_model", "description", "acc", "gyr")
_SENSOR_KEYS = (*TERMS, "se")


def _rms(values: Iterable[float]) -> float:
    v = list(values)
    return math.sqrt(sum(x * x for x in v) / len(v))


def _geomean(values: Iterable[float]) -> float:
    v = list(values)
    return math.exp(sum(math.log(x) for x in v) / len(v))


def _triad(term: str, axes: Vec3) -> float:
    """The one value of a per-axis term (module docstring)."""
    if len(set(axes)) == 1:
        return axes[0]
    return _geomean(axes) if term == "bias_instability_tau_s" else _rms(axes)


@dataclass(frozen=True)
class SensorNoise:
    """The noise terms of one triad (``acc`` in m/s^2, ``gyr`` in rad/s; module docstring).

    Each term is the triad's value or ``None`` (not given). ``per_axis``, ``se_values`` and
    ``sources`` are ``(term, value)`` pairs; read them with :meth:`axes`, :meth:`se` and
    :meth:`source`. ``sources`` is provenance only: it is not part of equality.
    """

    noise_density: float | None = None
    bias_instability: float | None = None
    bias_instability_tau_s: float | None = None
    random_walk: float | None = None
    per_axis: tuple[tuple[str, Vec3], ...] = ()
    se_values: tuple[tuple[str, float | Vec3], ...] = ()
    sources: tuple[tuple[str, str], ...] = field(default=(), compare=False)

    def value(self, term: str) -> float | None:
        """The triad value of ``term`` (``None``: not given)."""
        if term not in TERMS:
            raise KeyError(term)
        v = getattr(self, term)
        return None if v is None else float(v)

    def axes(self, term: str) -> Vec3 | None:
        """The ``[x, y, z]`` values of ``term`` when it was given per axis, else ``None``."""
        return dict(self.per_axis).get(term)

    def se(self, term: str) -> float | None:
        """The standard error of the triad value of ``term``, where known."""
        got = dict(self.se_values).get(term)
        if got is None or isinstance(got, int | float):
            return got
        return _triad_se(self.axes(term), got)

    def source(self, term: str) -> str:
        """Where ``term`` came from: ``file``, ``sensor model``, ``measured`` or ``not given``."""
        if self.value(term) is None:
            return "not given"
        return dict(self.sources).get(term, "file")

    @property
    def given(self) -> tuple[str, ...]:
        """The terms that have a value."""
        return tuple(t for t in TERMS if getattr(self, t) is not None)

    def with_source(self, source: str) -> SensorNoise:
        """A copy whose given terms all come from ``source``."""
        if source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES}, got {source!r}")
        return _replace_sources(self, tuple((t, source) for t in self.given))


def _replace_sources(s: SensorNoise, sources: tuple[tuple[str, str], ...]) -> SensorNoise:
    from dataclasses import replace

    return replace(s, sources=sources)


def _triad_se(axes: Vec3 | None, se: Vec3) -> float:
    """The standard error of the quadratic mean of three values from theirs (first order)."""
    if axes is None or not any(axes):
        return _rms(se) / math.sqrt(3.0)
    rms = _rms(axes)
    return math.sqrt(sum((v * s) ** 2 for v, s in zip(axes, se, strict=True))) / (3.0 * rms)


@dataclass(frozen=True)
class NoiseModel:
    """A unit's noise model: the accelerometer and gyro terms (either may be all "not given")."""

    acc: SensorNoise = field(default_factory=SensorNoise)
    gyr: SensorNoise = field(default_factory=SensorNoise)
    description: str = field(default="", compare=False)

    def sensor(self, sensor: Sensor) -> SensorNoise:
        """The terms of ``sensor`` (``acc`` or ``gyr``)."""
        if sensor not in SENSORS:
            raise KeyError(sensor)
        return self.acc if sensor == "acc" else self.gyr

    @property
    def empty(self) -> bool:
        """Whether no term is given."""
        return not (self.acc.given or self.gyr.given)

    def kalibr(self) -> dict[str, float]:
        """Kalibr ``imu.yaml`` noise values the model gives (SI units, as Kalibr documents them:
        densities per sqrt(Hz), random walks per s per sqrt(Hz), gyro in rad/s); the keys of
        terms that are not given are absent."""
        out: dict[str, float] = {}
        for (sensor, term), key in KALIBR_KEYS.items():
            v = self.sensor(sensor).value(term)
            if v is not None:
                out[key] = v
        return out


# --------------------------------------------------------------------------------------- parsing


def _suggest(value: str, choices: Sequence[str]) -> str:
    close = difflib.get_close_matches(value, list(choices), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _fail(source: str, name: str, message: str) -> ConfigError:
    return ConfigError(f"{source}: field {name!r} {message}")


def _unknown(source: str, name: str, key: str, allowed: Sequence[str], where: str) -> ConfigError:
    hint = _suggest(key, allowed)
    if key in _FROM_KALIBR:
        sensor, term = _FROM_KALIBR[key]
        hint = f" (a Kalibr key: write it as {sensor}: {{{term}: ...}})"
    elif where != "sensor" and key in TERMS:
        hint = " (a noise term: it belongs under acc: or gyr:)"
    elif where == "sensor" and key in SENSORS:
        hint = f" (a sensor section: {key}: belongs beside, not inside, the other sensor)"
    return ConfigError(f"{source}: unknown field {name!r}{hint}; allowed: {', '.join(allowed)}")


def _number(source: str, name: str, value: Any) -> float:
    if isinstance(value, str):
        # YAML 1.1 reads 1e-3 (no decimal point) as text; it is the number the user meant
        with contextlib.suppress(ValueError):
            value = float(value)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _fail(source, name, f"must be a number or a list of three [x, y, z], got {value!r}")
    if not math.isfinite(value):
        raise _fail(source, name, f"must be finite, got {value!r}; give the value in SI units")
    return float(value)


def _values(source: str, name: str, value: Any) -> float | Vec3:
    if isinstance(value, list):
        if len(value) != 3:
            raise _fail(
                source,
                name,
                f"must be a number or a list of three [x, y, z], got {len(value)} values",
            )
        a, b, c = (_number(source, name, v) for v in value)
        return (a, b, c)
    return _number(source, name, value)


def _check_range(source: str, name: str, sensor: Sensor, term: str, vals: Vec3) -> None:
    unit = UNITS[sensor][term]
    for v in vals:
        if term == "bias_instability_tau_s" and not v > 0:
            raise _fail(source, name, f"must be a positive number of seconds, got {v!r}")
        if v < 0:
            raise _fail(source, name, f"must not be negative, got {v!r}; give its size in {unit}")
    top = MAX_VALUE[sensor][term]
    if max(vals) > top:
        hint = "; a gyro is in rad/s (deg/s x 0.01745)" if sensor == "gyr" else ""
        raise _fail(
            source,
            name,
            f"is {max(vals):g}, beyond {top:g} {unit} for any MEMS {_WHAT[sensor]}: write it "
            f"in {unit}{hint}",
        )


_WHAT = {"acc": "accelerometer", "gyr": "gyro"}


def _sensor(doc: Any, sensor: Sensor, *, source: str, prefix: str, origin: str) -> SensorNoise:
    where = f"{prefix}{sensor}"
    if doc is None:
        return SensorNoise()
    if not isinstance(doc, dict):
        raise _fail(
            source, where, f"must be a mapping of noise terms ({', '.join(TERMS)}), got {doc!r}"
        )
    for key in doc:
        if key not in _SENSOR_KEYS:
            raise _unknown(source, f"{where}.{key}", str(key), _SENSOR_KEYS, "sensor")
    values: dict[str, float] = {}
    per_axis: list[tuple[str, Vec3]] = []
    for term in TERMS:
        if doc.get(term) is None:
            continue
        name = f"{where}.{term}"
        got = _values(source, name, doc[term])
        vals: Vec3 = got if isinstance(got, tuple) else (got, got, got)
        _check_range(source, name, sensor, term, vals)
        values[term] = _triad(term, vals)
        if isinstance(got, tuple):
            per_axis.append((term, vals))
    if "bias_instability_tau_s" in values and "bias_instability" not in values:
        raise _fail(
            source,
            f"{where}.bias_instability_tau_s",
            f"is given without {where}.bias_instability; give both or neither",
        )
    se: list[tuple[str, float | Vec3]] = []
    raw_se = doc.get("se")
    if raw_se is not None:
        if not isinstance(raw_se, dict):
            raise _fail(source, f"{where}.se", f"must map term names to numbers, got {raw_se!r}")
        for key, value in raw_se.items():
            name = f"{where}.se.{key}"
            if key not in TERMS:
                raise _unknown(source, name, str(key), TERMS, "se")
            if key not in values:
                raise _fail(source, name, f"is the error of {where}.{key}, which is not given")
            if value is None:
                continue
            got = _values(source, name, value)
            vals = got if isinstance(got, tuple) else (got, got, got)
            if min(vals) < 0:
                raise _fail(source, name, f"must not be negative, got {value!r}")
            se.append((str(key), got))
    return SensorNoise(
        **values,
        per_axis=tuple(per_axis),
        se_values=tuple(se),
        sources=tuple((t, origin) for t in values),
    )


def parse_noise_sections(
    doc: Mapping[str, Any], *, source: str, prefix: str = "", origin: str = "file"
) -> tuple[SensorNoise, SensorNoise]:
    """The ``acc`` and ``gyr`` sections of a parsed noise document (module docstring).

    ``prefix`` is prepended to field names in messages (``noise.`` in a sensor-model file) and
    ``origin`` is the source of every term read (``file`` or ``sensor model``). Keys other than
    ``acc``/``gyr`` are the caller's to check.

    Raises
    ------
    ConfigError
        One line naming ``source`` and the field.
    """
    return (
        _sensor(doc.get("acc"), "acc", source=source, prefix=prefix, origin=origin),
        _sensor(doc.get("gyr"), "gyr", source=source, prefix=prefix, origin=origin),
    )


def parse_noise_model(text: str | bytes, *, source: str) -> NoiseModel:
    """Parse and validate a noise-model document (module docstring).

    Raises
    ------
    ConfigError
        One line naming ``source`` and the field: not YAML, not a noise model (no
        ``noise_model: 1``), an unknown field (with the closest name, or where a term belongs),
        a value that is not a number or three, negative, non-finite or beyond :data:`MAX_VALUE`.
    """
    doc = load_document(text, source=source)
    if not isinstance(doc, dict) or "noise_model" not in doc:
        what = "a mapping without" if isinstance(doc, dict) else f"a {type(doc).__name__}, not"
        kind = ""
        if isinstance(doc, dict) and {"name", "temp_range_c"} <= set(doc):
            kind = " (it looks like a sensor-model file: give its noise: section a file of its own)"
        elif isinstance(doc, dict) and set(doc) & set(_FROM_KALIBR):
            kind = " (it looks like a Kalibr imu.yaml)"
        raise ConfigError(
            f"{source}: not a noise-model file ({what} 'noise_model: {NOISE_MODEL_VERSION}'){kind}; "
            "write one with 'strapcal noise FILE -o noise.yaml' or see the format in "
            "strapcal.noise.model"
        )
    version = doc["noise_model"]
    if version != NOISE_MODEL_VERSION:
        raise _fail(
            source,
            "noise_model",
            f"is {version!r}; this strapcal reads noise_model: {NOISE_MODEL_VERSION}",
        )
    for key in doc:
        if key not in _TOP_KEYS:
            raise _unknown(source, str(key), str(key), _TOP_KEYS, "top")
    description = doc.get("description") or ""
    if not isinstance(description, str):
        raise _fail(source, "description", f"must be text, got {description!r}")
    acc, gyr = parse_noise_sections(doc, source=source)
    return NoiseModel(acc=acc, gyr=gyr, description=description)


def load_noise_model(path: str | Path) -> NoiseModel:
    """Read and validate a noise-model file (:func:`parse_noise_model`)."""
    data = read_user_file(path, what="noise-model file")
    return parse_noise_model(data, source=str(Path(path)))


# --------------------------------------------------------------------------------------- writing


def _num(v: float) -> float | int:
    return int(v) if float(v).is_integer() and abs(v) < 2**53 else float(f"{v:.6g}")


def sections_document(model: NoiseModel) -> dict[str, Any]:
    """The ``acc``/``gyr`` mappings of ``model`` (given terms only, per-axis values as lists,
    ``se`` where known); the document :func:`parse_noise_sections` reads back."""
    out: dict[str, Any] = {}
    for sensor in SENSORS:
        s = model.sensor(sensor)
        doc: dict[str, Any] = {}
        for term in s.given:
            axes = s.axes(term)
            doc[term] = [_num(v) for v in axes] if axes else _num(float(getattr(s, term)))
        se = {
            t: (_num(v) if isinstance(v, int | float) else [_num(x) for x in v])
            for t, v in s.se_values
        }
        if se:
            doc["se"] = se
        if doc:
            out[sensor] = doc
    return out


def dump_noise_model(model: NoiseModel) -> str:
    """The noise-model file of ``model``, with the units as comments; :func:`parse_noise_model`
    reads it back to an equal model (values rounded to 6 significant digits)."""
    lines = [
        "# strapcal noise model, SI units (those of Kalibr and ROS; the gyro in rad/s):",
        "#   noise_density: m/s^2/sqrt(Hz) (acc), rad/s/sqrt(Hz) (gyr)",
        "#   bias_instability: m/s^2, rad/s (IEEE B: Allan floor 0.664 B); its tau (Allan minimum): s",
        "#   random_walk: m/s^3/sqrt(Hz) (acc), rad/s^2/sqrt(Hz) (gyr)",
        "#   a list is [x, y, z]; se: standard errors; a term left out is not known",
    ]
    for sensor in SENSORS:
        s = model.sensor(sensor)
        missing = [t for t in TERMS if t not in s.given]
        if missing:
            lines.append(f"#   {sensor}: not given: {', '.join(missing)}")
    doc: dict[str, Any] = {"noise_model": NOISE_MODEL_VERSION}
    if model.description:
        doc["description"] = model.description
    doc.update(sections_document(model))
    body = yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=100)
    return "\n".join(lines) + "\n" + body


# ------------------------------------------------------------------------------ from measurement


class _Term(Protocol):
    """What this module reads of a :class:`strapcal.noise.terms.NoiseTerm`."""

    @property
    def value(self) -> float | None: ...
    @property
    def se(self) -> float | None: ...


class _Terms(Protocol):
    """What this module reads of a :class:`strapcal.noise.terms.NoiseTerms`."""

    @property
    def noise_density(self) -> _Term: ...
    @property
    def bias_instability(self) -> _Term: ...
    @property
    def bias_instability_tau_s(self) -> _Term: ...
    @property
    def random_walk(self) -> _Term: ...


def _measured(terms: Sequence[_Terms] | None, sensor: Sensor, *, what: str) -> SensorNoise:
    if not terms:
        return SensorNoise()
    if len(terms) != 3:
        raise ValueError(
            f"noise_model_from_terms: {sensor} needs the terms of 3 axes, got {len(terms)}"
        )
    values: dict[str, float] = {}
    per_axis: list[tuple[str, Vec3]] = []
    se: list[tuple[str, float | Vec3]] = []
    for term in TERMS:
        got = [getattr(t, term) for t in terms]
        if any(g.value is None or not math.isfinite(g.value) for g in got):
            continue  # a term some axis cannot resolve is not given for the triad
        vals: Vec3 = (float(got[0].value), float(got[1].value), float(got[2].value))
        if term == "bias_instability_tau_s" and min(vals) <= 0:
            continue
        values[term] = _triad(term, vals)
        per_axis.append((term, vals))
        errs = [g.se for g in got]
        if all(e is not None and math.isfinite(e) for e in errs):
            se.append((term, (float(errs[0]), float(errs[1]), float(errs[2]))))
    if "bias_instability" not in values:
        values.pop("bias_instability_tau_s", None)
        per_axis = [p for p in per_axis if p[0] != "bias_instability_tau_s"]
        se = [p for p in se if p[0] != "bias_instability_tau_s"]
    for term, vals in per_axis:
        top = MAX_VALUE[sensor][term]
        if max(vals) > top:
            unit = UNITS[sensor][term]
            raise FitError(
                f"{what}: the measured {sensor} {term}, {max(vals):.3g} {unit}, is beyond any "
                f"MEMS {_WHAT[sensor]} ({top:g}): the data are not in the units declared (check "
                "the sensor model or raw units) or the unit was not still"
            )
    return SensorNoise(
        **values,
        per_axis=tuple(per_axis),
        se_values=tuple(se),
        sources=tuple((t, "measured") for t in values),
    )


def noise_model_from_terms(
    acc_terms: Sequence[_Terms] | None,
    gyr_terms: Sequence[_Terms] | None,
    *,
    description: str = "",
    what: str = "measured noise",
) -> NoiseModel:
    """The noise model measured on each axis (:class:`strapcal.noise.terms.NoiseTerms` of x, y, z).

    ``acc_terms`` must be in m/s^2 and ``gyr_terms`` in rad/s (the model's units). A term is
    given for a triad only when all three axes resolve it (the notes of the terms say why one
    does not); its triad value is the axes' quadratic mean (geometric mean for the
    ``bias_instability_tau_s``), the three values and their standard errors are kept, and every
    term's source is ``measured``.

    ``what`` names the data in messages.

    Raises
    ------
    FitError
        A measured value beyond :data:`MAX_VALUE` (the data were not in SI units, or moved): a
        model that its own file format would refuse is never made.
    """
    return NoiseModel(
        acc=_measured(acc_terms, "acc", what=what),
        gyr=_measured(gyr_terms, "gyr", what=what),
        description=description,
    )
