"""Reading, validating, expanding and writing protocol documents (YAML).

A protocol document is a YAML mapping::

    name: eighteen_position          # a single path component (letters, digits, - _ .)
    version: 1                       # the document's own version, bumped when its meaning changes
    description: ...
    sensor: acc                      # acc | gyr | both
    options: {min_static_s: 1.0}     # free mapping, read by the stages that understand it
    steps:
      - {kind: static, duration_s: 1, gravity: +z, label: "+z up", prompt: "..."}
      - sweep: {kind: static, axis: x, tilt_about: y, from_deg: -90, to_deg: 90, step_deg: 5,
                duration_s: 1}
      - repeat: {times: 3, steps: [...]}

Step entries
------------
A plain step is a mapping of :class:`~strapcal.protocols.model.Step` fields. Vectors (``gravity``,
``rate_axis``) are given as a list of three numbers of unit norm (within :data:`UNIT_TOLERANCE`,
then normalised) or as an axis expression such as ``+z``, ``-x`` or ``+x-y`` (the normalised sum
of signed platform axes). ``gravity`` is the direction an ideal accelerometer triad reads at rest
(``+z`` up is ``(0, 0, 1)``); it is omitted (``null``) where unknown, e.g. hand-held poses.

Kind-specific rules: ``static`` steps take no rate or angle; ``rate`` steps need ``rate_axis``
and ``rate_dps``; ``rotation`` steps take ``rate_axis`` and ``angle_deg`` together (a known
rotation) or neither (a free hand motion to the next pose); a rotation's ``gravity``, where
given, is the pose it starts from.

Generators keep schedules short; the loader expands them into plain steps:

``sweep`` with ``kind: static``
    ``axis`` (the sensitive axis exercised), ``tilt_about`` (the rotation axis; either may be
    omitted, see below), ``from_deg``, ``to_deg``, ``step_deg``, ``duration_s``; optional
    ``label``, ``prompt``, ``temperature_c``. Pose ``k`` at tilt ``a`` reads
    ``gravity = sin(a) e_axis + cos(a) e_ref`` where ``e_ref`` is the third axis (the axis that
    points up at 0 deg), so the swept axis goes through ``g sin(a)`` as in the paper's Eq. (9).
    A missing ``tilt_about`` defaults to the first axis of ``x, y, z`` other than ``axis`` and
    a missing ``axis`` to the first axis other than ``tilt_about``.
``sweep`` with ``kind: rate``
    ``axis`` (an axis expression or vector), ``from_dps``, ``to_dps``, ``step_dps``,
    ``duration_s``; optional ``gravity`` (default: the spin axis points up, i.e. the axis is
    spun vertical), ``label``, ``prompt``, ``temperature_c``.
``repeat``
    ``steps`` (a list of entries, generators allowed) repeated ``times`` times, or once per
    chamber set-point of ``temperatures_c`` (the set-point is applied to every inner step without
    one). ``soak_s`` (optional, set-points only) adds a static soak step at the start of each
    set-point, in the pose of the first inner step. ``{i}`` in labels and prompts is replaced by
    the 1-based repetition number and ``{t}`` by the set-point.

Free hand-held schedules
------------------------
``options: {free_poses: true}`` declares that the recording holds *any number* of poses: the
first static segment is the initial rest (whatever its length), every later static segment is a
pose and the motion between two of them is a rotation. The steps must then be the template of
such a session, checked on loading: a ``static`` first step (the initial rest), then free
``rotation`` steps (no ``rate_axis``/``angle_deg``) alternating with ``static`` poses of unknown
``gravity``, at least one of each, and no ``rate`` step::

    options: {free_poses: true, min_static_s: 1}
    steps:
      - {kind: static, duration_s: 5, label: initial rest}
      - repeat:
          times: 12          # nominal: what the simulator records and the prompts list
          steps:
            - {kind: rotation, duration_s: 2, label: 'move {i}'}
            - {kind: static, duration_s: 3, label: 'pose {i}'}

The repetition count is only the nominal schedule; detection matches every pose of the recording
(:mod:`strapcal.segment.detect`), so a pose count (``n_poses``) cannot be declared beside it.

Declared tolerances
-------------------
``options: {tolerances: {pose_deg: 0.5, turn_deg: 2.0, rate_fraction: 1.0e-4}}`` declares how
well the schedule holds its assumed geometry (:class:`~strapcal.protocols.model.Tolerances`);
only these keys, each a finite number within :data:`RANGES`.

Every error is a :class:`~strapcal.errors.ConfigError` with a one-line message naming the source,
the entry (``steps[3]`` or ``steps[3].repeat.steps[1]``), the bad key or value and the fix.
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from strapcal.datasets import validate_id
from strapcal.errors import ConfigError
from strapcal.protocols.model import TOLERANCE_KEYS, Protocol, Step, Vec3
from strapcal.yamlsafe import safe_load

__all__ = [
    "PROTOCOL_KEYS",
    "STEP_KEYS",
    "STEP_KINDS",
    "UNIT_TOLERANCE",
    "dump",
    "get",
    "names",
    "parse",
    "read",
]

STEP_KINDS = ("static", "rate", "rotation")
PROTOCOL_KEYS = ("name", "version", "description", "sensor", "options", "steps")
STEP_KEYS = (
    "kind",
    "duration_s",
    "label",
    "gravity",
    "rate_axis",
    "rate_dps",
    "angle_deg",
    "temperature_c",
    "prompt",
)
GENERATORS = ("sweep", "repeat")
#: libyaml's safe loader where PyYAML has it (10x faster on long schedules), else PyYAML's own.
_LOADER: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
SENSORS = ("acc", "gyr", "both")
#: Largest accepted deviation of a numeric direction vector's norm from 1 (it is then normalised).
UNIT_TOLERANCE = 1e-3

_STATIC_SWEEP_KEYS = (
    "kind",
    "axis",
    "tilt_about",
    "from_deg",
    "to_deg",
    "step_deg",
    "duration_s",
    "label",
    "prompt",
    "temperature_c",
)
_RATE_SWEEP_KEYS = (
    "kind",
    "axis",
    "from_dps",
    "to_dps",
    "step_dps",
    "duration_s",
    "gravity",
    "label",
    "prompt",
    "temperature_c",
)
_REPEAT_KEYS = ("times", "temperatures_c", "soak_s", "steps")
_AXES = ("x", "y", "z")
_AXIS_EXPR = re.compile(r"^([+-]?[xyz])+$")
_AXIS_TERM = re.compile(r"([+-]?)([xyz])")


def _err(source: str, where: str, message: str) -> ConfigError:
    loc = f"{source}: {where}: " if where else f"{source}: "
    return ConfigError(loc + message)


def _did_you_mean(key: str, valid: Sequence[str]) -> str:
    close = difflib.get_close_matches(key, list(valid), n=1)
    return f" (did you mean {close[0]!r}?)" if close else f" (valid keys: {', '.join(valid)})"


def _check_keys(entry: Mapping[str, Any], valid: Sequence[str], *, source: str, where: str) -> None:
    for key in entry:
        if key not in valid:
            raise _err(source, where, f"unknown key {key!r}{_did_you_mean(str(key), valid)}")


#: Physical ranges of the protocol's numbers: key -> (lowest, highest, unit). A step is at most a
#: week (a long Allan recording is hours), a rate within what any MEMS gyro or rate table
#: reaches, a temperature within what a chamber holds.
RANGES: dict[str, tuple[float, float, str]] = {
    "duration_s": (0.0, 7 * 86400.0, "s"),
    "soak_s": (0.0, 7 * 86400.0, "s"),
    "rate_dps": (-20000.0, 20000.0, "deg/s"),
    "from_dps": (-20000.0, 20000.0, "deg/s"),
    "to_dps": (-20000.0, 20000.0, "deg/s"),
    "step_dps": (0.0, 40000.0, "deg/s"),
    "angle_deg": (-36000.0, 36000.0, "deg"),
    "from_deg": (-360.0, 360.0, "deg"),
    "to_deg": (-360.0, 360.0, "deg"),
    "step_deg": (0.0, 720.0, "deg"),
    "temperature_c": (-100.0, 200.0, "C"),
    "temperatures_c": (-100.0, 200.0, "C"),
    # declared tolerances (options.tolerances): a pose off by more than 10 deg, a turn by more
    # than 30 deg or a rate by more than 10 % is not a tolerance but a different schedule
    "pose_deg": (0.0, 10.0, "deg"),
    "turn_deg": (0.0, 30.0, "deg"),
    "rate_fraction": (0.0, 0.1, "(fraction)"),
}

#: At most this many steps in one protocol (a sweep of a tiny step would otherwise build
#: millions); the largest shipped protocol has a few hundred.
MAX_STEPS = 10000


def _number(value: Any, *, source: str, where: str, key: str, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _err(source, where, f"{key} must be a number, got {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise _err(source, where, f"{key} must be finite, got {value!r}")
    if positive and out <= 0:
        raise _err(source, where, f"{key} must be > 0, got {value!r}")
    if key in RANGES:
        low, high, unit = RANGES[key]
        if not low <= out <= high:
            raise _err(source, where, f"{key} {value!r} is outside {low:g} to {high:g} {unit}")
    return out


def _text(value: Any, *, source: str, where: str, key: str) -> str:
    if not isinstance(value, str):
        raise _err(source, where, f"{key} must be a string, got {value!r}")
    return value


def _vector(value: Any, *, source: str, where: str, key: str) -> Vec3:
    """A unit direction from an axis expression (``+x-y``) or a near-unit 3-list."""
    if isinstance(value, str):
        expr = value.replace(" ", "")
        if not _AXIS_EXPR.match(expr):
            raise _err(
                source,
                where,
                f"{key} {value!r} is not an axis expression; use e.g. '+z', '-x', '+x+y' "
                "or a list of three numbers",
            )
        v = [0.0, 0.0, 0.0]
        for sign, axis in _AXIS_TERM.findall(expr):
            v[_AXES.index(axis)] += -1.0 if sign == "-" else 1.0
        n = math.sqrt(sum(c * c for c in v))
        if n == 0.0:
            raise _err(source, where, f"{key} {value!r} cancels to the zero vector")
        return (v[0] / n, v[1] / n, v[2] / n)
    if not isinstance(value, list | tuple) or len(value) != 3:
        raise _err(
            source,
            where,
            f"{key} must be a list of three numbers or an axis expression like '+z', got {value!r}",
        )
    comps = [_number(c, source=source, where=where, key=key) for c in value]
    n = math.sqrt(sum(c * c for c in comps))
    if abs(n - 1.0) > UNIT_TOLERANCE:
        raise _err(
            source,
            where,
            f"{key} {list(value)!r} has norm {n:.6g}, not 1 (tolerance {UNIT_TOLERANCE:g}); "
            "give a unit vector or an axis expression such as '+x+y'",
        )
    if abs(n - 1.0) < 1e-12:
        return (comps[0], comps[1], comps[2])
    return (comps[0] / n, comps[1] / n, comps[2] / n)


def _plain_step(entry: Mapping[str, Any], *, source: str, where: str) -> Step:
    _check_keys(entry, STEP_KEYS, source=source, where=where)
    if "kind" not in entry:
        raise _err(source, where, f"missing field 'kind' (one of {', '.join(STEP_KINDS)})")
    kind = entry["kind"]
    if kind not in STEP_KINDS:
        raise _err(
            source, where, f"unknown step kind {kind!r}; valid kinds: {', '.join(STEP_KINDS)}"
        )
    if "duration_s" not in entry:
        raise _err(source, where, "missing field 'duration_s' (nominal seconds, > 0)")
    duration = _number(
        entry["duration_s"], source=source, where=where, key="duration_s", positive=True
    )

    def opt_num(key: str) -> float | None:
        value = entry.get(key)
        return None if value is None else _number(value, source=source, where=where, key=key)

    def opt_vec(key: str) -> Vec3 | None:
        value = entry.get(key)
        return None if value is None else _vector(value, source=source, where=where, key=key)

    gravity = opt_vec("gravity")
    rate_axis = opt_vec("rate_axis")
    rate_dps = opt_num("rate_dps")
    angle_deg = opt_num("angle_deg")
    temperature_c = opt_num("temperature_c")
    label = _text(entry.get("label", ""), source=source, where=where, key="label")
    prompt = _text(entry.get("prompt", ""), source=source, where=where, key="prompt")
    if kind == "static":
        for key, value in (
            ("rate_axis", rate_axis),
            ("rate_dps", rate_dps),
            ("angle_deg", angle_deg),
        ):
            if value is not None:
                raise _err(source, where, f"a static step takes no {key!r}; remove it")
    elif kind == "rate":
        if rate_axis is None or rate_dps is None:
            missing = "rate_axis" if rate_axis is None else "rate_dps"
            raise _err(
                source,
                where,
                f"missing field {missing!r} (a rate step needs rate_axis and rate_dps)",
            )
        if angle_deg is not None:
            raise _err(source, where, "a rate step takes no 'angle_deg'; remove it")
    else:
        if (rate_axis is None) != (angle_deg is None):
            missing = "rate_axis" if rate_axis is None else "angle_deg"
            raise _err(
                source,
                where,
                f"missing field {missing!r} (a rotation step takes rate_axis and angle_deg "
                "together, or neither for a free motion)",
            )
        if rate_dps is not None:
            raise _err(source, where, "a rotation step takes no 'rate_dps'; remove it")
    return Step(
        kind=kind,
        duration_s=duration,
        label=label,
        gravity=gravity,
        rate_axis=rate_axis,
        rate_dps=rate_dps,
        angle_deg=angle_deg,
        temperature_c=temperature_c,
        prompt=prompt,
    )


def _grid(start: float, stop: float, step: float, *, source: str, where: str) -> list[float]:
    if step <= 0:
        raise _err(source, where, f"sweep step must be > 0, got {step!r}")
    span = stop - start
    n_float = span / step
    if n_float > MAX_STEPS:
        raise _err(
            source,
            where,
            f"sweep from {start:g} to {stop:g} by {step:g} has more than "
            f"{MAX_STEPS} steps; use a larger step",
        )
    n = round(n_float)
    if n < 0 or abs(n_float - n) > 1e-9:
        raise _err(
            source,
            where,
            f"sweep from {start:g} to {stop:g} is not a whole number of steps of {step:g}",
        )
    return [start + k * step for k in range(n + 1)]


def _fmt(value: float) -> str:
    return f"{value:+g}"


def _sweep(spec: Any, *, source: str, where: str) -> list[Step]:
    if not isinstance(spec, Mapping):
        raise _err(source, where, f"sweep must be a mapping, got {spec!r}")
    kind = spec.get("kind")
    if kind == "static":
        _check_keys(spec, _STATIC_SWEEP_KEYS, source=source, where=where)
        axis, about = spec.get("axis"), spec.get("tilt_about")
        for key, value in (("axis", axis), ("tilt_about", about)):
            if value is not None and value not in _AXES:
                raise _err(source, where, f"{key} must be one of x, y, z, got {value!r}")
        if axis is None and about is None:
            raise _err(source, where, "missing field 'tilt_about' (or 'axis') of the static sweep")
        if about is None:
            about = next(a for a in _AXES if a != axis)
        if axis is None:
            axis = next(a for a in _AXES if a != about)
        if axis == about:
            raise _err(source, where, f"axis and tilt_about are both {axis!r}; they must differ")
        ref = next(a for a in _AXES if a not in (axis, about))
        for key in ("from_deg", "to_deg", "step_deg", "duration_s"):
            if key not in spec:
                raise _err(source, where, f"missing field {key!r} of the static sweep")
        angles = _grid(
            _number(spec["from_deg"], source=source, where=where, key="from_deg"),
            _number(spec["to_deg"], source=source, where=where, key="to_deg"),
            _number(spec["step_deg"], source=source, where=where, key="step_deg"),
            source=source,
            where=where,
        )
        out = []
        for k, angle in enumerate(angles):
            a = math.radians(angle)
            g = [0.0, 0.0, 0.0]
            g[_AXES.index(axis)] = math.sin(a)
            g[_AXES.index(ref)] = math.cos(a)
            label = spec.get("label") or f"{axis} tilt {_fmt(angle)} deg about {about}"
            prompt = spec.get("prompt") or (
                f"Tilt the unit about {about} so that {axis} reads {math.sin(a):+.3f} g "
                f"({_fmt(angle)} deg from {ref} up) and keep it still"
            )
            entry = {
                "kind": "static",
                "duration_s": spec["duration_s"],
                "gravity": g,
                "label": str(label).replace("{i}", str(k + 1)),
                "prompt": str(prompt).replace("{i}", str(k + 1)),
                "temperature_c": spec.get("temperature_c"),
            }
            out.append(_plain_step(entry, source=source, where=where))
        return out
    if kind == "rate":
        _check_keys(spec, _RATE_SWEEP_KEYS, source=source, where=where)
        for key in ("axis", "from_dps", "to_dps", "step_dps", "duration_s"):
            if key not in spec:
                raise _err(source, where, f"missing field {key!r} of the rate sweep")
        axis_vec = _vector(spec["axis"], source=source, where=where, key="axis")
        gravity = spec.get("gravity")
        gravity_vec = (
            axis_vec
            if gravity is None
            else _vector(gravity, source=source, where=where, key="gravity")
        )
        rates = _grid(
            _number(spec["from_dps"], source=source, where=where, key="from_dps"),
            _number(spec["to_dps"], source=source, where=where, key="to_dps"),
            _number(spec["step_dps"], source=source, where=where, key="step_dps"),
            source=source,
            where=where,
        )
        axis_name = spec["axis"] if isinstance(spec["axis"], str) else "axis"
        out = []
        for k, rate in enumerate(rates):
            label = spec.get("label") or f"{axis_name} {_fmt(rate)} deg/s"
            prompt = spec.get("prompt") or (
                f"Mount the unit with {axis_name} vertical on the rate table and spin at "
                f"{_fmt(rate)} deg/s"
            )
            entry = {
                "kind": "rate",
                "duration_s": spec["duration_s"],
                "rate_axis": list(axis_vec),
                "rate_dps": rate,
                "gravity": list(gravity_vec),
                "label": str(label).replace("{i}", str(k + 1)),
                "prompt": str(prompt).replace("{i}", str(k + 1)),
                "temperature_c": spec.get("temperature_c"),
            }
            out.append(_plain_step(entry, source=source, where=where))
        return out
    raise _err(source, where, f"unknown sweep kind {kind!r}; valid kinds: static, rate")


def _with(step: Step, **changes: Any) -> Step:
    values = {key: getattr(step, key) for key in STEP_KEYS}
    values.update(changes)
    return Step(**values)


def _repeat(spec: Any, *, source: str, where: str) -> list[Step]:
    if not isinstance(spec, Mapping):
        raise _err(source, where, f"repeat must be a mapping, got {spec!r}")
    _check_keys(spec, _REPEAT_KEYS, source=source, where=where)
    if "steps" not in spec:
        raise _err(source, where, "missing field 'steps' of the repeat")
    times, temps = spec.get("times"), spec.get("temperatures_c")
    if (times is None) == (temps is None):
        raise _err(source, where, "give exactly one of 'times' or 'temperatures_c'")
    if times is not None and (isinstance(times, bool) or not isinstance(times, int) or times < 1):
        raise _err(source, where, f"times must be a positive integer, got {times!r}")
    if isinstance(times, int) and times > MAX_STEPS:
        raise _err(source, where, f"times {times} is more than {MAX_STEPS} repetitions")
    setpoints: list[float | None]
    if temps is not None:
        if not isinstance(temps, list) or not temps:
            raise _err(source, where, f"temperatures_c must be a non-empty list, got {temps!r}")
        setpoints = [_number(t, source=source, where=where, key="temperatures_c") for t in temps]
    elif isinstance(times, int):
        setpoints = [None] * times
    soak = spec.get("soak_s")
    if soak is not None:
        if temps is None:
            raise _err(source, where, "soak_s needs temperatures_c (a soak at each set-point)")
        soak = _number(soak, source=source, where=where, key="soak_s", positive=True)
    inner = _expand(spec["steps"], source=source, where=f"{where}.repeat")
    if not inner:
        raise _err(source, where, "repeat has no steps")
    if len(inner) * len(setpoints) > MAX_STEPS:
        raise _err(
            source,
            where,
            f"the repeat makes {len(inner) * len(setpoints)} steps, more than {MAX_STEPS}",
        )
    out: list[Step] = []
    for k, setpoint in enumerate(setpoints):
        subst = {"{i}": str(k + 1), "{t}": "" if setpoint is None else f"{setpoint:g}"}

        def fill(text: str, subst: dict[str, str] = subst) -> str:
            for key, value in subst.items():
                text = text.replace(key, value)
            return text

        if soak is not None:
            first = inner[0]
            out.append(
                Step(
                    kind="static",
                    duration_s=soak,
                    label=f"soak {setpoint:g} C",
                    gravity=first.gravity,
                    temperature_c=setpoint,
                    prompt=f"Let the chamber settle at {setpoint:g} C with the unit still",
                )
            )
        for step in inner:
            temp = step.temperature_c if step.temperature_c is not None else setpoint
            out.append(
                _with(step, label=fill(step.label), prompt=fill(step.prompt), temperature_c=temp)
            )
    return out


def _expand(entries: Any, *, source: str, where: str) -> list[Step]:
    if not isinstance(entries, list):
        raise _err(source, where, f"steps must be a list, got {type(entries).__name__}")
    out: list[Step] = []
    for i, entry in enumerate(entries):
        here = f"{where}.steps[{i}]" if where else f"steps[{i}]"
        if not isinstance(entry, Mapping):
            raise _err(source, here, f"a step must be a mapping, got {entry!r}")
        gens = [key for key in GENERATORS if key in entry]
        if gens:
            if len(entry) != 1:
                extra = sorted(str(k) for k in entry if k != gens[0])
                raise _err(source, here, f"a {gens[0]!r} entry takes no sibling keys, got {extra}")
            if gens[0] == "sweep":
                out.extend(_sweep(entry["sweep"], source=source, where=here))
            else:
                out.extend(_repeat(entry["repeat"], source=source, where=here))
        else:
            out.append(_plain_step(entry, source=source, where=here))
        if len(out) > MAX_STEPS:
            raise _err(source, here, f"the protocol has more than {MAX_STEPS} steps")
    return out


def _check_free_poses(options: Mapping[str, Any], steps: list[Step], *, source: str) -> None:
    """Validate ``options.free_poses`` and the shape of a free hand-held schedule."""
    if "free_poses" not in options:
        return
    flag = options["free_poses"]
    if not isinstance(flag, bool):
        raise _err(source, "options.free_poses", f"must be true or false, got {flag!r}")
    if not flag:
        return
    if "n_poses" in options:
        raise _err(
            source,
            "options.n_poses",
            "a free_poses protocol takes any number of poses; remove n_poses",
        )
    if steps[0].kind != "static":
        raise _err(
            source,
            "steps[0]",
            f"a free_poses protocol starts with its initial rest (a static step), got "
            f"{steps[0].kind!r}",
        )
    if len(steps) < 3:
        raise _err(
            source,
            "steps",
            "a free_poses protocol needs an initial rest, then at least one free rotation and "
            "one pose",
        )
    for k, step in enumerate(steps[1:], start=1):
        want = "rotation" if k % 2 else "static"
        if step.kind != want:
            raise _err(
                source,
                f"expanded step {k} ({step.label or step.kind})",
                f"a free_poses protocol alternates free rotations and poses after the initial "
                f"rest; expected a {want} step, got {step.kind!r}",
            )
        if step.kind == "rotation" and step.angle_deg is not None:
            raise _err(
                source,
                f"expanded step {k} ({step.label or step.kind})",
                "the rotations of a free_poses protocol are free motions; remove rate_axis "
                "and angle_deg",
            )
        if step.kind == "static" and step.gravity is not None:
            raise _err(
                source,
                f"expanded step {k} ({step.label or step.kind})",
                "the poses of a free_poses protocol have unknown gravity; remove gravity",
            )


def _check_tolerances(options: Mapping[str, Any], *, source: str) -> None:
    """Validate ``options.tolerances`` (see :class:`strapcal.protocols.model.Tolerances`)."""
    if "tolerances" not in options:
        return
    tol = options["tolerances"]
    where = "options.tolerances"
    if not isinstance(tol, Mapping):
        raise _err(
            source, where, f"must be a mapping like {{pose_deg: 0.5, turn_deg: 2}}, got {tol!r}"
        )
    _check_keys(tol, TOLERANCE_KEYS, source=source, where=where)
    for key, value in tol.items():
        _number(value, source=source, where=where, key=str(key))


def _canonical(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _canonical(value[k]) for k in sorted(value, key=str)}
    if isinstance(value, list | tuple):
        return [_canonical(v) for v in value]
    return value


def parse(yaml_text: str, *, source: str) -> Protocol:
    """Parse, validate and expand a protocol document.

    Parameters
    ----------
    yaml_text
        The YAML document (see the module docstring).
    source
        Where the text comes from (a path or ``<shipped:name>``), named in every error.

    Returns
    -------
    Protocol
        The protocol with all generators expanded into plain steps.

    Raises
    ------
    ConfigError
        One-line message naming the source, the entry and the bad key or value.

    Examples
    --------
    >>> p = parse("name: two\\nversion: 1\\nsteps:\\n- {kind: static, duration_s: 1, gravity: +z}\\n"
    ...           "- {kind: static, duration_s: 1, gravity: -z}\\n", source="<doc>")
    >>> [s.gravity for s in p.steps]
    [(0.0, 0.0, 1.0), (0.0, 0.0, -1.0)]
    """
    try:
        doc = safe_load(yaml_text, source=str(source), loader=_LOADER)  # refuses alias bombs
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        raise _err(source, "", f"not valid YAML{at}: {getattr(exc, 'problem', exc)}") from None
    if not isinstance(doc, Mapping):
        raise _err(
            source, "", "a protocol document must be a YAML mapping with name, version, steps"
        )
    _check_keys(doc, PROTOCOL_KEYS, source=source, where="")
    for key in ("name", "version", "steps"):
        if key not in doc:
            raise _err(source, "", f"missing field {key!r}")
    name = doc["name"]
    try:
        validate_id(name if isinstance(name, str) else repr(name), what="protocol name")
    except ValueError as exc:
        raise _err(source, "name", str(exc)) from None
    version = doc["version"]
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise _err(source, "version", f"must be a positive integer, got {version!r}")
    description = doc.get("description") or ""
    if not isinstance(description, str):
        raise _err(source, "description", f"must be a string, got {description!r}")
    sensor = doc.get("sensor", "both")
    if sensor not in SENSORS:
        raise _err(source, "sensor", f"unknown sensor {sensor!r}; valid: {', '.join(SENSORS)}")
    options = doc.get("options") or {}
    if not isinstance(options, Mapping):
        raise _err(source, "options", f"must be a mapping, got {options!r}")
    steps = _expand(doc["steps"], source=source, where="")
    if not steps:
        raise _err(source, "steps", "a protocol needs at least one step")
    _check_free_poses(options, steps, source=source)
    _check_tolerances(options, source=source)
    return Protocol(
        name=name,
        version=version,
        description=description.strip(),
        steps=tuple(steps),
        sensor=sensor,
        options=_canonical(dict(options)),
    )


def dump(protocol: Protocol) -> str:
    """The canonical YAML of ``protocol`` (expanded steps, fixed key order, exact floats).

    ``parse(dump(p), source=...) == p`` for every valid protocol; the text is what sessions
    embed as ``protocol_yaml`` and what cache keys hash.
    """
    doc = protocol.to_dict()
    doc["options"] = _canonical(doc["options"])
    return yaml.safe_dump(
        doc, sort_keys=False, default_flow_style=None, allow_unicode=True, width=10_000
    )


def read(path: str | Path) -> Protocol:
    """Read and parse a user protocol file (errors name the file)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read protocol file ({exc.strerror})") from None
    return parse(text, source=str(p))


def _load_shipped() -> dict[str, Protocol]:
    out: dict[str, Protocol] = {}
    folder = resources.files("strapcal.protocols").joinpath("data")
    for item in sorted(folder.iterdir(), key=lambda f: f.name):
        if not item.name.endswith(".yaml"):
            continue
        source = f"<shipped:{item.name}>"
        protocol = parse(item.read_text(encoding="utf-8"), source=source)
        if protocol.name + ".yaml" != item.name:
            raise ConfigError(f"{source}: name {protocol.name!r} does not match the file name")
        out[protocol.name] = protocol
    return out


_SHIPPED: dict[str, Protocol] = _load_shipped()


def names() -> list[str]:
    """Names of the shipped protocols, sorted."""
    return sorted(_SHIPPED)


def get(name: str) -> Protocol:
    """The shipped protocol ``name`` (held in memory; no file I/O).

    Raises
    ------
    ConfigError
        Unknown name, with the closest shipped names.
    """
    try:
        return _SHIPPED[name]
    except KeyError:
        close = difflib.get_close_matches(str(name), list(_SHIPPED), n=3)
        hint = f" (did you mean {', '.join(close)}?)" if close else ""
        raise ConfigError(
            f"unknown protocol {name!r}{hint}; shipped: {', '.join(names())}"
        ) from None
