"""Calibration files: strapcal's versioned format, imucal JSON import/export, Kalibr imu.yaml.

strapcal format (JSON, or the same document as YAML)::

    {"format": "strapcal-calibration", "format_version": 1,
     "unit": ..., "session": ..., "date": ... | null, "method": ..., "sensor_model": ...,
     "tool_version": ..., "input_hashes": {file: sha256},
     "site": {"gravity": m/s^2, "source": ...} | null,             # gravity the fit used
     "acc": {"raw_unit": ..., "offset": [3], "scale": [3],          # F_o = g0 (x - offset)/scale
             "conversion_source": ..., "session": ..., "temp_c": ...,
             "unit": "m/s^2",                                        # of the calibrated output
             "frame_rotation": [[3x3]],                              # optional, default identity
             "parameters": {name: {"value", "se", "observable", "uom"}},
             "linear": {"matrix": [[3x3]], "offset": [3]}},          # derived, see below
     "gyr": {... as acc, "unit": "deg/s",                           # w_o = (x - offset)/scale
             "g_sensitivity": [[3x3]]} | null,                       # optional, deg/s per m/s^2
     "temperature_model": {"method": ..., "rows": [THERMAL rows]} | null,
     "noise": {kalibr key: value} | null}                            # measured noise only

``linear`` is written for the reader's convenience and never read back: the whole chain as one
affine map ``output = matrix (raw - offset)`` (exact when ``S_nl = 0``; absent otherwise; the
gyro's g-sensitivity term is separate). ``temperature_model`` holds the :data:`strapcal.thermal.THERMAL`
rows of the calibration's method: each modelled parameter is then evaluated at the sample's
temperature instead of taken from ``parameters``.

The calibrated outputs are ``F^p = R acc_forward(p_a, F_o)`` (Eq. 14, ``R`` the frame rotation)
and ``w^p = gyr_forward(p_g, w_o - G F^p)`` (Eq. 15, ``G`` the g-sensitivity); see
:mod:`strapcal.apply`. Unobservable parameters are stored with ``value: null`` and applied at
their nominal value 0.

imucal (mad-lab-fau/imucal, ``FerrarisCalibrationInfo``, format 2.0.0) calibrates
``a = R_a^-1 K_a^-1 (x - b_a)`` and ``w = R_g^-1 K_g^-1 (x_g - K_ga a - b_g)``. Export maps the
strapcal chain onto these matrices (exact when ``S_nl = 0``; otherwise refused); import
decomposes ``(K_a R_a)^-1 = R L`` into a rotation ``R`` (``frame_rotation``) and the
lower-triangular platform-gauge matrix ``L`` of Eq. (6), so imported files reproduce imucal's
output exactly.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from numpy.typing import NDArray

from strapcal import __version__
from strapcal.calibration.result import SensorResult, finite_or_none
from strapcal.calibration.site import Site
from strapcal.errors import ConfigError, InputError
from strapcal.fit.ferraris import rl_decompose
from strapcal.models import (
    ACC_PARAMS,
    ACC_UOM,
    G0,
    GYR_PARAMS,
    GYR_UOM,
    acc_matrix,
    gyr_matrix,
)
from strapcal.noise.model import NoiseModel
from strapcal.yamlsafe import safe_load

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "KALIBR_ASSUMED_NOISE",
    "OUTPUT_UNITS",
    "Calibration",
    "SensorCalibration",
    "calibration_from_results",
    "check_output_path",
    "dumps_calibration",
    "from_imucal_json",
    "loads_calibration",
    "noise_from_allan",
    "read_calibration",
    "temperature_model_of",
    "to_imucal_json",
    "to_kalibr_yaml",
    "with_provenance",
    "write_text_atomic",
]

FORMAT = "strapcal-calibration"
FORMAT_VERSION = 1
IMUCAL_FORMAT_VERSION = "2.0.0"

#: Units of the calibrated outputs.
OUTPUT_UNITS = {"acc": "m/s^2", "gyr": "deg/s"}

#: Kalibr noise values written only with ``--assume-noise`` when the unit has no measured noise
#: model (the Kalibr documentation's example values for a consumer MEMS IMU; marked as assumed in
#: the exported file). SI units: m/s^2/sqrt(Hz), m/s^3/sqrt(Hz), rad/s/sqrt(Hz), rad/s^2/sqrt(Hz).
KALIBR_ASSUMED_NOISE: dict[str, float] = {
    "accelerometer_noise_density": 1.86e-03,
    "accelerometer_random_walk": 4.33e-04,
    "gyroscope_noise_density": 1.87e-04,
    "gyroscope_random_walk": 2.66e-05,
}

Array = NDArray[np.float64]


@dataclass(frozen=True)
class SensorCalibration:
    """Calibration of one triad: per-axis conversion plus the triad parameters.

    ``values``/``se``/``observable`` are keyed by :data:`strapcal.models.ACC_PARAMS` or
    :data:`strapcal.models.GYR_PARAMS`; ``values[name]`` is ``None`` when unobservable.
    """

    sensor: Literal["acc", "gyr"]
    raw_unit: str
    offset: tuple[float, float, float]
    scale: tuple[float, float, float]
    values: dict[str, float | None]
    se: dict[str, float | None] = field(default_factory=dict)
    observable: dict[str, bool] = field(default_factory=dict)
    matrix: tuple[tuple[float, ...], ...] | None = None  # acc frame rotation / gyro g-sensitivity
    conversion_source: str = ""
    session: str = ""
    temp_c: float | None = None

    @property
    def names(self) -> tuple[str, ...]:
        """Parameter names of this triad."""
        return ACC_PARAMS if self.sensor == "acc" else GYR_PARAMS

    def vector(self) -> Array:
        """Triad parameter vector (unobservable or missing -> nominal 0)."""
        return np.array([self.values.get(n) or 0.0 for n in self.names], dtype=np.float64)

    def matrix_or_default(self) -> Array:
        """Frame rotation (acc, default identity) or g-sensitivity (gyr, default zero)."""
        if self.matrix is None:
            return np.eye(3) if self.sensor == "acc" else np.zeros((3, 3))
        return np.asarray(self.matrix, dtype=np.float64)


@dataclass(frozen=True)
class Calibration:
    """A complete calibration of one unit (see the module docstring for the file format)."""

    unit: str
    session: str
    date: str
    method: str
    sensor_model: str
    acc: SensorCalibration
    gyr: SensorCalibration | None
    tool_version: str = ""
    input_hashes: dict[str, str] = field(default_factory=dict)
    noise: dict[str, float] | None = None
    temperature_model: dict[str, Any] | None = None
    comment: str = ""
    format_version: int = FORMAT_VERSION
    site_gravity: float | None = None
    site_source: str = ""


# --------------------------------------------------------------------------------------------
# strapcal format
# --------------------------------------------------------------------------------------------


def _sensor_doc(s: SensorCalibration) -> dict[str, Any]:
    uom = ACC_UOM if s.sensor == "acc" else GYR_UOM
    doc: dict[str, Any] = {
        "raw_unit": s.raw_unit,
        "offset": [float(v) for v in s.offset],
        "scale": [float(v) for v in s.scale],
        "conversion_source": s.conversion_source,
        "session": s.session,
        "temp_c": s.temp_c,
        "unit": OUTPUT_UNITS[s.sensor],
        "parameters": {
            n: {
                "value": s.values.get(n),
                "se": s.se.get(n),
                "observable": bool(s.observable.get(n, s.values.get(n) is not None)),
                "uom": uom[n],
            }
            for n in s.names
        },
    }
    if s.matrix is not None:
        key = "frame_rotation" if s.sensor == "acc" else "g_sensitivity"
        doc[key] = [[float(v) for v in row] for row in s.matrix]
    if s.sensor == "gyr" or not np.any(s.vector()[9:12]):
        t, off = _linear(s)
        doc["linear"] = {"matrix": t.tolist(), "offset": off.tolist()}
    return doc


def _linear(s: SensorCalibration) -> tuple[Array, Array]:
    """The chain of ``s`` as ``output = T (raw - offset)`` (accelerometer without ``S_nl``; the
    gyro's g-sensitivity term excluded); also the basis of the imucal export."""
    if s.sensor == "acc":
        p = s.vector()
        return _acc_matrix_of(s), np.array(s.offset) - np.array(s.scale) * p[3:6] / G0
    q = s.vector()
    return _gyr_matrix_of(s), np.array(s.offset) - np.array(s.scale) * q[6:9]


def _doc(cal: Calibration) -> dict[str, Any]:
    return {
        "format": FORMAT,
        "format_version": cal.format_version,
        "unit": cal.unit,
        "session": cal.session,
        "date": cal.date or None,
        "method": cal.method,
        "sensor_model": cal.sensor_model,
        "tool_version": cal.tool_version,
        "input_hashes": dict(sorted(cal.input_hashes.items())),
        "comment": cal.comment,
        "site": None
        if cal.site_gravity is None
        else {"gravity": float(cal.site_gravity), "source": cal.site_source},
        "acc": _sensor_doc(cal.acc),
        "gyr": None if cal.gyr is None else _sensor_doc(cal.gyr),
        "temperature_model": cal.temperature_model,
        "noise": cal.noise,
    }


def dumps_calibration(cal: Calibration, *, fmt: Literal["json", "yaml"] = "json") -> str:
    """Serialise ``cal`` to the strapcal JSON (or YAML) document."""
    doc = _doc(cal)
    if fmt == "yaml":
        return yaml.safe_dump(doc, sort_keys=False)
    return json.dumps(doc, indent=2) + "\n"


def _vec3(doc: dict[str, Any], key: str, where: str) -> tuple[float, float, float]:
    v = doc.get(key)
    if not isinstance(v, list) or len(v) != 3:
        raise ConfigError(f"{where}.{key}: expected a list of 3 numbers, got {v!r}")
    try:
        a, b, c = (float(x) for x in v)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}.{key}: expected numbers, got {v!r}") from None
    return (a, b, c)


def _mat3(v: Any, where: str) -> tuple[tuple[float, ...], ...]:
    try:
        m = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: expected a 3x3 matrix, got {v!r}") from None
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise ConfigError(f"{where}: expected a finite 3x3 matrix, got shape {m.shape}")
    return tuple(tuple(float(x) for x in row) for row in m)


def _sensor_from(doc: Any, sensor: Literal["acc", "gyr"], source: str) -> SensorCalibration:
    where = f"{source}: {sensor}"
    if not isinstance(doc, dict):
        raise ConfigError(f"{where}: expected a mapping, got {type(doc).__name__}")
    names = ACC_PARAMS if sensor == "acc" else GYR_PARAMS
    params = doc.get("parameters")
    if not isinstance(params, dict):
        raise ConfigError(f"{where}.parameters: missing or not a mapping")
    unknown = sorted(set(params) - set(names))
    if unknown:
        raise ConfigError(f"{where}.parameters: unknown parameter {unknown[0]!r}")
    values: dict[str, float | None] = {}
    se: dict[str, float | None] = {}
    obs: dict[str, bool] = {}
    for n in names:
        entry = params.get(n, {"value": None})
        if not isinstance(entry, dict):
            raise ConfigError(f"{where}.parameters.{n}: expected a mapping with 'value'")
        val = entry.get("value")
        if val is not None and not isinstance(val, int | float):
            raise ConfigError(f"{where}.parameters.{n}.value: expected a number or null")
        values[n] = None if val is None else float(val)
        s = entry.get("se")
        se[n] = None if s is None else float(s)
        obs[n] = bool(entry.get("observable", val is not None))
    raw_unit = doc.get("raw_unit")
    if not isinstance(raw_unit, str) or not raw_unit:
        raise ConfigError(f"{where}.raw_unit: missing (e.g. 'counts', 'm/s^2', 'deg/s')")
    key = "frame_rotation" if sensor == "acc" else "g_sensitivity"
    matrix = None if doc.get(key) is None else _mat3(doc[key], f"{where}.{key}")
    scale = _vec3(doc, "scale", where)
    if any(v == 0 or not math.isfinite(v) for v in scale):
        raise ConfigError(f"{where}.scale: every per-axis scale must be finite and non-zero")
    temp = doc.get("temp_c")
    if temp is not None and not isinstance(temp, int | float):
        raise ConfigError(f"{where}.temp_c: expected a number or null, got {temp!r}")
    return SensorCalibration(
        sensor=sensor,
        raw_unit=raw_unit,
        offset=_vec3(doc, "offset", where),
        scale=scale,
        values=values,
        se=se,
        observable=obs,
        matrix=matrix,
        conversion_source=str(doc.get("conversion_source") or ""),
        session=str(doc.get("session") or ""),
        temp_c=None if temp is None else float(temp),
    )


def loads_calibration(
    text: str, *, source: str = "<calibration>", sensor_model: str | None = None
) -> Calibration:
    """Parse a strapcal calibration document (JSON or YAML).

    Raises :class:`ConfigError` with one line for an unknown format version, a document that is
    not a strapcal calibration, or (with ``sensor_model``) a file made for another sensor.
    """
    try:
        doc = json.loads(text)
    except json.JSONDecodeError:
        try:
            doc = safe_load(text, source=source)  # aliases bounded, as in every user file
        except yaml.YAMLError as exc:
            raise ConfigError(
                f"{source}: neither JSON nor YAML ({exc.__class__.__name__})"
            ) from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        if isinstance(doc, dict) and "cal_type" in doc:
            raise ConfigError(
                f"{source}: this is an imucal file; convert it with 'strapcal import-cal'"
            )
        raise ConfigError(f"{source}: not a strapcal calibration (no 'format: {FORMAT}')")
    version = doc.get("format_version")
    if version != FORMAT_VERSION:
        raise ConfigError(
            f"{source}: calibration format_version {version!r} is not supported "
            f"(this strapcal reads version {FORMAT_VERSION}); upgrade strapcal or re-export"
        )
    model = str(doc.get("sensor_model") or "")
    if sensor_model is not None and model != sensor_model:
        raise ConfigError(
            f"{source}: calibration is for sensor model {model!r}, the data are {sensor_model!r}"
        )
    for key in ("unit", "session", "method"):
        if not isinstance(doc.get(key), str):
            raise ConfigError(f"{source}: field {key!r} missing or not a string")
    noise = doc.get("noise")
    if noise is not None and not (
        isinstance(noise, dict) and all(isinstance(v, int | float) for v in noise.values())
    ):
        raise ConfigError(f"{source}: noise: expected a mapping of names to numbers or null")
    site = doc.get("site")
    gravity: float | None = None
    if site is not None:
        if not isinstance(site, dict) or not isinstance(site.get("gravity"), int | float):
            raise ConfigError(f"{source}: site: expected {{gravity: m/s^2, source: ...}} or null")
        gravity = float(site["gravity"])
    return Calibration(
        unit=doc["unit"],
        session=doc["session"],
        date=str(doc.get("date") or ""),
        method=doc["method"],
        sensor_model=model,
        acc=_sensor_from(doc.get("acc"), "acc", source),
        gyr=None if doc.get("gyr") is None else _sensor_from(doc["gyr"], "gyr", source),
        tool_version=str(doc.get("tool_version") or ""),
        input_hashes={str(k): str(v) for k, v in (doc.get("input_hashes") or {}).items()},
        noise=None if noise is None else {str(k): float(v) for k, v in noise.items()},
        temperature_model=_temperature_model(doc.get("temperature_model"), source),
        comment=str(doc.get("comment") or ""),
        site_gravity=gravity,
        site_source=str((site or {}).get("source") or ""),
    )


def _temperature_model(value: Any, source: str) -> dict[str, Any] | None:
    """A file's ``temperature_model`` checked against :data:`strapcal.thermal.THERMAL`."""
    if value is None:
        return None
    from strapcal.thermal import THERMAL

    where = f"{source}: temperature_model"
    if not isinstance(value, dict) or not isinstance(value.get("method"), str):
        raise ConfigError(f"{where}: expected {{method: ..., rows: [...]}} or null")
    rows = value.get("rows")
    if not isinstance(rows, list) or not rows:
        raise ConfigError(f"{where}.rows: expected a non-empty list of thermal model rows")
    for i, r in enumerate(rows):
        missing = sorted(set(THERMAL) - set(r)) if isinstance(r, dict) else ["(not a mapping)"]
        if missing:
            raise ConfigError(f"{where}.rows[{i}]: missing field {missing[0]!r}")
    return {"method": value["method"], "rows": rows}


def read_calibration(path: str | Path, *, sensor_model: str | None = None) -> Calibration:
    """Read a strapcal calibration file (``.json``, ``.yaml``/``.yml``)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{p}: cannot read calibration ({exc.strerror})") from None
    return loads_calibration(text, source=str(p), sensor_model=sensor_model)


def check_output_path(path: str | Path) -> Path:
    """``path`` as an output file: its folder must exist and it must not be a folder.

    Raises
    ------
    InputError
        One line naming the path and what to do.
    """
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{p}: is a folder; give a file name such as {p / 'unit.cal.json'}")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"{p}: folder {parent} does not exist; create it or write elsewhere")
    return p


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (temp file in the same folder, fsync, rename).

    Raises :class:`InputError` (one line, nothing written) for a missing folder.
    """
    p = check_output_path(path)
    try:
        fd, tmp = tempfile.mkstemp(dir=p.parent if str(p.parent) else ".", prefix=f".{p.name}.")
    except OSError as exc:
        raise InputError(f"{p}: cannot write ({exc.strerror})") from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


# --------------------------------------------------------------------------------------------
# imucal
# --------------------------------------------------------------------------------------------


def _acc_matrix_of(s: SensorCalibration) -> Array:
    """Linear map raw -> F^p of the (S_nl-free) accelerometer chain: F^p = T_a (x - x0)."""
    p = s.vector()
    m = acc_matrix(*p[0:3])
    return (
        s.matrix_or_default() @ m @ np.diag(1.0 / (1.0 + p[6:9])) @ np.diag(G0 / np.array(s.scale))
    )


def _gyr_matrix_of(s: SensorCalibration) -> Array:
    q = s.vector()
    m = gyr_matrix(*q[0:6])
    return np.asarray(m @ np.diag(1.0 / (1.0 + q[9:12])) @ np.diag(1.0 / np.array(s.scale)))


def _k_r(a: NDArray[np.floating[Any]]) -> tuple[Array, Array]:
    """Split ``A = K R`` with ``K`` diagonal (row norms) and unit-norm rows of ``R`` (imucal)."""
    k = np.linalg.norm(a, axis=1)
    return np.diag(k).astype(np.float64), np.asarray(a / k[:, None], dtype=np.float64)


def to_imucal_json(cal: Calibration, *, comment: str | None = None) -> str:
    """Export to imucal's ``FerrarisCalibrationInfo`` JSON (``cal_type: "Ferraris"``).

    Raises :class:`ConfigError` when the calibration uses terms imucal cannot express
    (accelerometer nonlinearity ``S_nl``) or has no gyro part.
    """
    acc, gyr = cal.acc, cal.gyr
    if gyr is None:
        raise ConfigError("imucal export needs a gyro calibration; this file has none")
    if cal.temperature_model is not None:
        raise ConfigError(
            "imucal export: the calibration has a temperature model and imucal's has none; "
            "export the file in strapcal format, or the thermal parameters with export-thermal"
        )
    p = acc.vector()
    if np.any(p[9:12] != 0):
        raise ConfigError(
            "imucal export: accelerometer nonlinearity S_nl is non-zero and imucal's model has "
            "no such term; refit with S_nl fixed at 0"
        )
    # F^p = R M D (g0/S_f)(x - o + S_f b / g0)  ->  imucal b_a = o - S_f b / g0
    t_a, b_a = _linear(acc)
    k_a, r_a = _k_r(np.linalg.inv(t_a))
    t_g, b_g = _linear(gyr)
    k_g, r_g = _k_r(np.linalg.inv(t_g))
    # w_o = (x - o)/S_f - G F^p  ->  raw offset K_ga a with K_ga = diag(S_f) G
    k_ga = np.diag(np.array(gyr.scale)) @ gyr.matrix_or_default()
    doc = {
        "acc_unit": "m/s^2",
        "gyr_unit": "deg/s",
        "from_acc_unit": acc.raw_unit,
        "from_gyr_unit": gyr.raw_unit,
        "comment": comment
        if comment is not None
        else f"strapcal {cal.method} {cal.unit}/{cal.session}",
        "K_a": k_a.tolist(),
        "R_a": r_a.tolist(),
        "b_a": b_a.tolist(),
        "K_g": k_g.tolist(),
        "R_g": r_g.tolist(),
        "K_ga": k_ga.tolist(),
        "b_g": b_g.tolist(),
        "cal_type": "Ferraris",
        "_format_version": IMUCAL_FORMAT_VERSION,
    }
    return json.dumps(doc, indent=4) + "\n"


def from_imucal_json(
    text: str,
    *,
    unit: str,
    session: str,
    sensor_model: str,
    source: str = "<imucal>",
    date: str = "",
) -> Calibration:
    """Import imucal's Ferraris/Turntable JSON as a strapcal :class:`Calibration`.

    The per-axis conversion becomes ``offset = b`` with ``S_f = g0 / L_jj`` (acc) and
    ``S_f = 1 / W_jj`` (gyro), so the triad parameters carry only the angles (and, for the gyro,
    the full misalignment of Eq. 7); the rotation ``R`` of ``(K_a R_a)^-1 = R L`` is kept as the
    accelerometer frame rotation and ``K_ga`` as the gyro g-sensitivity.
    """
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{source}: not JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(doc, dict) or "cal_type" not in doc:
        raise ConfigError(f"{source}: not an imucal calibration (no 'cal_type')")
    if doc["cal_type"] not in ("Ferraris", "Turntable"):
        raise ConfigError(
            f"{source}: imucal cal_type {doc['cal_type']!r} is not supported (Ferraris, Turntable)"
        )
    ver = str(doc.get("_format_version", "1.0.0"))
    if ver.split(".")[0] != IMUCAL_FORMAT_VERSION.split(".")[0]:
        raise ConfigError(
            f"{source}: imucal format version {ver} is not supported (need {IMUCAL_FORMAT_VERSION}); "
            "convert it with imucal.legacy first"
        )
    if doc.get("acc_unit", "m/s^2") != "m/s^2" or doc.get("gyr_unit", "deg/s") != "deg/s":
        raise ConfigError(
            f"{source}: output units {doc.get('acc_unit')!r}/{doc.get('gyr_unit')!r} are not "
            "m/s^2 and deg/s"
        )
    try:
        mats = {
            k: np.asarray(doc[k], dtype=np.float64) for k in ("K_a", "R_a", "K_g", "R_g", "K_ga")
        }
        vecs = {k: np.asarray(doc[k], dtype=np.float64) for k in ("b_a", "b_g")}
    except KeyError as exc:
        raise ConfigError(f"{source}: field {exc.args[0]!r} missing") from None
    for k, v in mats.items():
        if v.shape != (3, 3):
            raise ConfigError(f"{source}: {k} must be 3x3, got shape {v.shape}")
    t_a = np.linalg.inv(mats["K_a"] @ mats["R_a"])
    rot, low = rl_decompose(t_a)
    if np.linalg.det(rot) < 0:
        raise ConfigError(f"{source}: the accelerometer matrix includes a reflection")
    d = np.diag(low)
    m = low / d[None, :]
    acc_vals: dict[str, float | None] = dict.fromkeys(ACC_PARAMS, 0.0)
    acc_vals.update(theta_yz=m[1, 0], theta_xy=-m[2, 0], theta_zx=m[2, 1])
    acc = SensorCalibration(
        sensor="acc",
        raw_unit=str(doc.get("from_acc_unit") or "m/s^2"),
        offset=tuple(float(v) for v in vecs["b_a"]),  # type: ignore[arg-type]
        scale=tuple(float(v) for v in G0 / d),  # type: ignore[arg-type]
        values={k: float(v) if v is not None else None for k, v in acc_vals.items()},
        observable=dict.fromkeys(ACC_PARAMS, True),
        matrix=_mat3(rot, f"{source}: R"),
    )
    w = np.linalg.inv(mats["K_g"] @ mats["R_g"])
    wd = np.diag(w)
    mg = w / wd[None, :]  # M_g with unit diagonal, Eq. (7)
    gyr_vals: dict[str, float | None] = dict.fromkeys(GYR_PARAMS, 0.0)
    gyr_vals.update(
        phi_yz=-mg[0, 1], phi_zy=mg[0, 2], phi_xz=mg[1, 0],
        phi_zx=-mg[1, 2], phi_xy=mg[2, 0], phi_yx=mg[2, 1],
    )  # fmt: skip
    s_g = 1.0 / wd
    gyr = SensorCalibration(
        sensor="gyr",
        raw_unit=str(doc.get("from_gyr_unit") or "deg/s"),
        offset=tuple(float(v) for v in vecs["b_g"]),  # type: ignore[arg-type]
        scale=tuple(float(v) for v in s_g),  # type: ignore[arg-type]
        values={k: float(v) if v is not None else None for k, v in gyr_vals.items()},
        observable=dict.fromkeys(GYR_PARAMS, True),
        matrix=_mat3(np.diag(1.0 / s_g) @ mats["K_ga"], f"{source}: K_ga"),
    )
    return Calibration(
        unit=unit,
        session=session,
        date=date,
        method="imucal_" + str(doc["cal_type"]).lower(),
        sensor_model=sensor_model,
        acc=acc,
        gyr=gyr,
        comment=str(doc.get("comment") or ""),
    )


# --------------------------------------------------------------------------------------------
# Kalibr
# --------------------------------------------------------------------------------------------


def to_kalibr_yaml(
    cal: Calibration,
    *,
    rate_hz: float,
    rostopic: str = "/imu0",
    assume_noise: bool = False,
    noise_model: NoiseModel | None = None,
    noise_source: str = "",
) -> str:
    """Kalibr ``imu.yaml``: noise densities and random walks (SI), topic and rate.

    The noise values come from ``noise_model`` where given (:class:`strapcal.noise.model.NoiseModel`,
    e.g. the file ``strapcal noise -o`` writes, named ``noise_source``; its terms are in Kalibr's
    units already: m/s^2/sqrt(Hz), m/s^3/sqrt(Hz), rad/s/sqrt(Hz), rad/s^2/sqrt(Hz)), else from
    ``cal.noise``, the unit's measured noise. A value neither gives refuses the export, unless
    ``assume_noise``: the missing values are then :data:`KALIBR_ASSUMED_NOISE`, each marked as
    assumed in the file. Each line says where its value came from.

    Raises
    ------
    ConfigError
        A value is not given and ``assume_noise`` is false.
    """
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ConfigError(f"kalibr export: --rate must be a positive number of Hz, got {rate_hz}")
    noise = dict(cal.noise or {})
    tags = {k: "measured" for k in noise}
    if noise_model is not None:
        where = f" {noise_source}" if noise_source else ""
        for key, value in noise_from_allan(noise_model).items():
            noise[key] = value
            sensor, term = _KALIBR_TERMS[key]
            tags[key] = f"noise model{where} ({noise_model.sensor(sensor).source(term)})"
    assumed = [k for k in KALIBR_ASSUMED_NOISE if k not in noise]
    if assumed and not assume_noise:
        what = "no measured noise model" if not noise else f"no measured {assumed[0]}"
        if noise_model is not None:
            what = f"no {assumed[0]} in the noise model{where}"
        raise ConfigError(
            f"kalibr export: calibration {cal.unit}/{cal.session} has {what}; measure the "
            "unit's noise (strapcal noise on a long static recording, then --noise FILE) or "
            "pass --assume-noise to write assumed values, marked as such"
        )
    lines = [
        f"# Kalibr IMU noise model exported by strapcal {cal.tool_version}".rstrip(),
        f"# unit {cal.unit}, session {cal.session}, calibration method {cal.method}",
    ]
    if assumed:
        lines.append(
            "# ASSUMED, NOT MEASURED (--assume-noise; Kalibr's example values for a consumer "
            "MEMS IMU): " + ", ".join(assumed)
        )
    for key, example in KALIBR_ASSUMED_NOISE.items():
        val = noise.get(key, example)
        tag = "assumed, not measured" if key in assumed else tags[key]
        lines.append(f"{key}: {val:.6e}  # {tag}")
    lines.append(f"rostopic: {rostopic}")
    lines.append(f"update_rate: {float(rate_hz):.6g}")
    return "\n".join(lines) + "\n"


def with_provenance(
    cal: Calibration, *, tool_version: str, input_hashes: dict[str, str]
) -> Calibration:
    """A copy of ``cal`` carrying the tool version and the hashes of its inputs."""
    return replace(cal, tool_version=tool_version, input_hashes=dict(input_hashes))


def calibration_from_results(
    results: Sequence[SensorResult],
    *,
    unit: str,
    sensor_model: str,
    site: Site,
    sessions: Mapping[str, str] | None = None,
    date: str = "",
    tool_version: str | None = None,
    input_hashes: Mapping[str, str] | None = None,
    temperature_model: dict[str, Any] | None = None,
    noise: Mapping[str, float] | None = None,
    comment: str = "",
) -> Calibration:
    """The :class:`Calibration` of one unit from the calibration core's results: the one way a
    calibration file is made from a fit (``strapcal calibrate -o`` and the ``calibration.file``
    stage).

    Parameters
    ----------
    results
        One accelerometer :class:`~strapcal.calibration.result.SensorResult` and at most one
        gyro result, all of one method. A gyro result that determined nothing is left out (the
        file then has no gyro part, and ``apply`` writes no gyro values).
    unit, sensor_model
        The unit and its sensor model (``""``: none, the raw units are SI-like or counts whose
        conversion came from the data).
    site
        The gravity the fits used.
    sessions
        The session of each sensor's result (``{"acc": ..., "gyr": ...}``); the file's
        ``session`` lists them.
    date, tool_version, input_hashes
        Provenance: the recording's date (``""``: unknown), the strapcal version (default this
        one) and the sha256 of each input.
    temperature_model, noise
        The unit's temperature model (``{"method", "rows"}``, see the module docstring) and its
        measured Kalibr noise values, where it has them.

    Raises
    ------
    ConfigError
        No accelerometer result, two results of one sensor, or results of different methods.
    """
    by: dict[str, SensorResult] = {}
    for r in results:
        if r.sensor in by:
            raise ConfigError(f"calibration of {unit}: two {r.sensor} results; give one each")
        by[r.sensor] = r
    if "acc" not in by:
        raise ConfigError(f"calibration of {unit}: no accelerometer result")
    methods = sorted({r.method for r in by.values()})
    if len(methods) != 1:
        raise ConfigError(
            f"calibration of {unit}: results of several methods ({', '.join(methods)}); a "
            "calibration file holds one"
        )
    sess = dict(sessions or {})

    def part(r: SensorResult) -> SensorCalibration:
        values = {n: finite_or_none(r.params.get(n)) for n in r.names}
        cal = SensorCalibration(
            sensor=r.sensor,
            raw_unit=r.conversion.raw_unit,
            offset=r.conversion.offset,
            scale=r.conversion.scale,
            values=values,
            se={n: finite_or_none(r.se.get(n)) for n in r.names},
            observable={n: bool(r.observable.get(n)) for n in r.names},
            conversion_source=r.conversion.source,
            session=sess.get(r.sensor, ""),
            temp_c=finite_or_none(r.temp_c),
        )
        if not np.array_equal(cal.vector(), np.asarray(r.vector, dtype=np.float64)):
            raise ConfigError(
                f"calibration of {unit}: the {r.sensor} {r.method} result corrects data with "
                "parameters it does not state; cannot write it as a file"
            )
        return cal

    gyr = by.get("gyr")
    named = list(dict.fromkeys(v for k in ("acc", "gyr") if (v := sess.get(k))))
    return Calibration(
        unit=unit,
        session=",".join(named),
        date=date,
        method=methods[0],
        sensor_model=sensor_model,
        acc=part(by["acc"]),
        gyr=part(gyr) if gyr is not None and gyr.determined else None,
        tool_version=__version__ if tool_version is None else tool_version,
        input_hashes=dict(input_hashes or {}),
        noise=None if noise is None else {str(k): float(v) for k, v in noise.items()},
        temperature_model=temperature_model,
        comment=comment,
        site_gravity=float(site.gravity),
        site_source=site.source,
    )


def temperature_model_of(thermal: Any, *, unit: str, method: str) -> dict[str, Any] | None:
    """The ``temperature_model`` of a file from a :data:`strapcal.thermal.THERMAL` table: the
    rows of ``unit`` and ``method`` fitted over both directions (``None`` when there are none)."""
    import polars as pl

    if thermal is None or thermal.height == 0:
        return None
    rows = thermal.filter(
        (pl.col("unit") == unit) & (pl.col("method") == method) & (pl.col("direction") == "all")
    ).sort(["sensor", "parameter"])
    if rows.height == 0:
        return None
    return {"method": method, "rows": rows.to_dicts()}


#: The noise-model term behind each Kalibr key.
_KALIBR_TERMS: dict[str, tuple[Literal["acc", "gyr"], str]] = {
    "accelerometer_noise_density": ("acc", "noise_density"),
    "accelerometer_random_walk": ("acc", "random_walk"),
    "gyroscope_noise_density": ("gyr", "noise_density"),
    "gyroscope_random_walk": ("gyr", "random_walk"),
}


def noise_from_allan(results: Any) -> dict[str, float]:
    """Kalibr noise values from a noise model, or noise densities from Allan results.

    A :class:`strapcal.noise.model.NoiseModel` (``strapcal noise``, the ``noise.allan`` stage, a
    noise-model file or a sensor model's datasheet section) gives all four Kalibr values it has:
    the white noise densities ``N`` and the bias random walks ``K`` (its units are Kalibr's, so
    no conversion; the triad value of per-axis terms, :meth:`~strapcal.noise.model.NoiseModel.kalibr`).

    Allan results of the certificate (:class:`strapcal.report.noise.AllanResult`) give only the
    densities: the white-noise coefficient ``N`` (``random_walk``: deg/sqrt(h) for gyros,
    m/s/sqrt(h) for accelerometers) converted to SI per sqrt(Hz) and averaged over the axes;
    that analysis does not fit ``K``, so a Kalibr export from it needs a noise model for the
    random walks (or ``--assume-noise``).
    """
    if isinstance(results, NoiseModel):
        return results.kalibr()
    acc = [float(r.random_walk) / 60.0 for r in results if str(r.channel).startswith("acc")]
    gyr = [
        float(r.random_walk) / 60.0 * math.pi / 180.0
        for r in results
        if str(r.channel).startswith("gyr")
    ]
    out: dict[str, float] = {}
    if acc:
        out["accelerometer_noise_density"] = float(np.mean(acc))
    if gyr:
        out["gyroscope_noise_density"] = float(np.mean(gyr))
    return out
