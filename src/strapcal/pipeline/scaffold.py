"""The pipeline.yaml that ``strapcal init`` writes: stages that calibrate the project's data.

:func:`survey` reads the sessions already under ``datasets/`` (protocol, temperature);
:func:`pipeline_yaml` turns them (or protocol names given with ``--protocol``) into a commented
pipeline whose fit stages calibrate every session: Ferraris (``fit.ferraris``), hand-held
(``fit.handheld``), 18-position (``fit.acc_triad``), 18-direction rate table
(``fit.gyr_triad``), tilt sweep and per-axis rate table (``fit.axis``), temperature
(``thermal.fit``). The certificate's certified method and required inputs are those of the fits
written, so the certificate certifies what the pipeline computes.

Which fit calibrates which protocol is :data:`strapcal.report._common.PROTOCOL_FITS`, the table
the certificate also uses to say why a session has no coefficients.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from strapcal.datasets import (
    SAMPLES_FILE,
    SESSION_FILE,
    parse_session_yaml,
    scan_datasets,
    validate_id,
)
from strapcal.errors import ConfigError
from strapcal.report._common import FITS, Fit, fit_of_protocol

__all__ = ["FoundSession", "pipeline_yaml", "protocol_sessions", "survey"]

#: Sessions of one fit whose temperatures span at least this much get a temperature model.
THERMAL_SPAN_C = 5.0


@dataclass(frozen=True)
class FoundSession:
    """One session a generated pipeline calibrates (``unit``/``session`` empty for a protocol
    named with ``--protocol`` and no data yet)."""

    unit: str
    session: str
    protocol: str
    fit: Fit | None
    temp_c: float | None


def _rotation_method(doc: str | bytes, source: str) -> str | None:
    from strapcal.calibration.core import rotation_method
    from strapcal.protocols import parse

    return rotation_method(parse(doc if isinstance(doc, str) else doc.decode(), source=source))


def _classify(protocol: str, *, session_dir: Path | None, project: Path | None) -> Fit | None:
    """The fit of a protocol: shipped names by :data:`PROTOCOL_FITS`, a project's own protocol
    (session protocol.yaml or ``protocols/<name>.yaml``) by its steps."""
    fit = fit_of_protocol(protocol)
    if fit is not None:
        return fit
    candidates = []
    if session_dir is not None:
        candidates.append(session_dir / "protocol.yaml")
    if project is not None:
        candidates += [project / "protocols" / f"{protocol}.yaml", project / "protocols" / f"{protocol}.yml"]  # fmt: skip
    for path in candidates:
        if path.is_file():
            return fit_of_protocol(protocol, _rotation_method(path.read_bytes(), str(path)))
    return None


def _mean_temp(path: Path) -> float | None:
    import polars as pl

    try:
        value = pl.scan_parquet(path).select(pl.col("temp_c").mean()).collect().item()
    except Exception:  # a session without temperatures (or unreadable: ingest says why)
        return None
    return float(value) if value is not None else None


def survey(project: str | Path) -> list[FoundSession]:
    """The sessions under ``project/datasets/`` with their protocol's fit and temperature.

    The temperature is the session's ``temperature_setpoint_c``, else the mean of its samples'
    ``temp_c`` (``None`` when it has none).

    Raises
    ------
    ConfigError
        A session folder without session.yaml, a folder that is a symlink leading outside the
        project, or an invalid session.yaml (each naming the path).
    """
    root = Path(project)
    out = []
    for unit, session, path in scan_datasets(root / "datasets", project=root):
        meta = parse_session_yaml(
            (path / SESSION_FILE).read_bytes(),
            source=str(path / SESSION_FILE),
            expect_unit=unit,
            expect_session=session,
        )
        temp = meta.temperature_setpoint_c
        if temp is None:
            temp = _mean_temp(path / SAMPLES_FILE)
        fit = _classify(meta.protocol, session_dir=path, project=root)
        out.append(FoundSession(unit, session, meta.protocol, fit, temp))
    return out


def protocol_sessions(
    names: Iterable[str], *, project: str | Path | None = None
) -> list[FoundSession]:
    """Stand-in sessions for protocols named with ``strapcal init --protocol`` (no data yet).

    Raises
    ------
    ConfigError
        A name that is neither a shipped protocol nor one of the project's ``protocols/``, or a
        protocol no fit calibrates.
    """
    from strapcal import protocols

    root = Path(project) if project is not None else None
    out = []
    for name in names:
        own = root is not None and any(
            (root / "protocols" / f"{name}{ext}").is_file() for ext in (".yaml", ".yml")
        )
        if not own and name not in protocols.names():
            import difflib

            close = difflib.get_close_matches(name, protocols.names(), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(
                f"--protocol {name!r}: not a shipped protocol{hint}; choose from "
                f"{', '.join(protocols.names())}"
            )
        fit = _classify(name, session_dir=None, project=root)
        if fit is None:
            raise ConfigError(
                f"--protocol {name!r}: no fit calibrates this protocol; give a protocol with "
                "Ferraris steps, free rotations, or one of the shipped ones"
            )
        out.append(FoundSession("", "", name, fit, None))
    return out


# --------------------------------------------------------------------------------- the text


def _flow(items: Sequence[str]) -> str:
    return "[" + ", ".join(items) + "]"


def _names(found: Sequence[FoundSession]) -> str:
    ids = [f"{s.unit}/{s.session}" for s in found if s.session]
    if not ids:
        return "no data yet"
    shown = ", ".join(ids[:6]) + (f" and {len(ids) - 6} more" if len(ids) > 6 else "")
    return shown


def _protocols(found: Sequence[FoundSession]) -> list[str]:
    return sorted({s.protocol for s in found})


def _registered(uses: str) -> bool:
    from strapcal.pipeline.registry import all_stages

    return uses in all_stages()


def _certified(kinds: set[str]) -> str:
    for kind in ("acc_triad", "gyr_triad", "ferraris", "handheld", "axis_acc", "axis_gyr"):
        if kind in kinds:
            return FITS[kind].method
    return FITS["thermal"].method


def pipeline_yaml(sessions: Sequence[FoundSession], *, project: str) -> str:
    """A commented pipeline.yaml whose stages calibrate ``sessions``.

    Sessions whose protocol no fit calibrates (a flight log, ``protocol: none``) are named in a
    comment and left to the ingest and report stages.
    """
    try:
        validate_id(project, what="project name")
    except ValueError:
        project = "my-imus"
    by_kind: dict[str, list[FoundSession]] = {}
    for s in sessions:
        if s.fit is not None:
            by_kind.setdefault(s.fit.kind, []).append(s)
    uncalibrated = [s for s in sessions if s.fit is None]
    kinds = set(by_kind)
    has_axis = bool(kinds & {"axis_acc", "axis_gyr"})
    rotation = [k for k in ("ferraris", "handheld") if k in kinds]
    # fits whose sessions span temperatures get a temperature model of their method
    thermal_methods = []
    for kind in ("acc_triad", "gyr_triad", "ferraris", "handheld", "axis_acc", "axis_gyr"):
        temps = [s.temp_c for s in by_kind.get(kind, []) if s.temp_c is not None]
        spread = max(temps) - min(temps) if temps else 0.0
        if spread >= THERMAL_SPAN_C and FITS[kind].method not in thermal_methods:
            thermal_methods.append(FITS[kind].method)
    has_thermal = "thermal" in kinds or bool(thermal_methods)
    method = _certified(kinds)

    lines = [
        "# strapcal pipeline (schema 1), written by `strapcal init` to calibrate:",
    ]
    for kind, found in sorted(by_kind.items()):
        fit = FITS[kind]
        lines.append(f"#   {fit.label} ({', '.join(_protocols(found))}): {_names(found)}")
    for s in uncalibrated:
        lines.append(
            f"#   {s.unit}/{s.session}: protocol {s.protocol!r}, which no fit calibrates "
            "(read by ingest and shown in the certificate only)"
        )
    lines += [
        "#",
        "# Stages run per unit (foreach: units) or over the fleet (collect: units); outputs are",
        "# cached under stages/ by content and recorded in pipeline.lock (commit that file).",
        "# `strapcal run` writes reports/<unit>.html and reports/fleet.html, and exits non-zero",
        "# when a unit ends without coefficients of the certified method (saying why).",
        "# Each fit stage picks its sessions by protocol name or session id (its `sessions` param);",
        "# a new session of one of these protocols is calibrated with no edit here.",
        "schema: 1",
        f"project: {project}",
        "",
        "# Every folder under datasets/ is a unit.",
        'units: {glob: "*"}',
        "",
        "# Shared values, referenced from stage params as ${params.name}. `site` is special: the",
        "# local gravity every fit calibrates against, declared once ({gravity: 9.8123} or",
        "# {latitude_deg: 52.1, height_m: 40}; default standard gravity 9.80665).",
        "params: {}",
        "",
        "# Python files (relative to this folder) that register extra stages.",
        "plugins: []",
        "",
        "stages:",
        "  ingest:",
        "    uses: ingest.datasets",
        "    foreach: units",
        "",
        "  # static poses, rate plateaus and rotations of each session, matched to its protocol",
        "  segment:",
        "    uses: segment.detect",
        "    foreach: units",
        "    deps: {samples: ingest.samples, sessions: ingest.sessions}",
    ]
    report_deps = [
        "      sessions: ingest.sessions",
        "      segments: segment.segments",
        "      samples: ingest.samples",
    ]
    required: list[str] = []
    # coefficient tables for the fleet stages, which read them through these three roles
    fleet_roles: dict[str, str] = {}
    axis_dep = ", axis: axis.coefficients" if has_axis else ""

    if has_axis:
        acc = _protocols(by_kind.get("axis_acc", []))
        gyr = _protocols(by_kind.get("axis_gyr", []))
        lines += [
            "",
            "  # per-axis linear fits (Tables 1 and 3, Eq. 9 and 16): "
            + _names(by_kind.get("axis_acc", []) + by_kind.get("axis_gyr", [])),
            "  axis:",
            "    uses: fit.axis",
            "    foreach: units",
            f"    params: {{acc_sessions: {_flow(acc)}, gyr_sessions: {_flow(gyr)}}}",
            "    deps: {segments: segment.segments, sessions: ingest.sessions}",
        ]
        report_deps += [
            "      axis_coefficients: axis.coefficients",
            "      axis_points: axis.points",
        ]
        required.append("axis_coefficients")
        fleet_roles["axis_coefficients"] = "axis.coefficients"
    if "acc_triad" in kinds:
        found = by_kind["acc_triad"]
        lines += [
            "",
            f"  # accelerometer triad (Table 2, Eq. 14) of each 18-position session: {_names(found)}",
            "  acc_triad:",
            "    uses: fit.acc_triad",
            "    foreach: units",
            f"    params: {{sessions: {_flow(_protocols(found))}}}",
            f"    deps: {{segments: segment.segments, sessions: ingest.sessions{axis_dep}}}",
        ]
        report_deps += [
            "      acc_coefficients: acc_triad.coefficients",
            "      acc_residuals: acc_triad.residuals",
        ]
        required.append("acc_coefficients")
        fleet_roles["acc_coefficients"] = "acc_triad.coefficients"
    if "gyr_triad" in kinds:
        found = by_kind["gyr_triad"]
        lines += [
            "",
            f"  # gyro triad (Table 4, Eq. 15) of each rate-table session: {_names(found)}",
        ]
        if "acc_triad" not in kinds:
            lines.append(
                "  # (no 18-position session: the gyro fit has no accelerometer reference and uses"
                " the norm residual)"
            )
        lines += [
            "  gyr_triad:",
            "    uses: fit.gyr_triad",
            "    foreach: units",
            f"    params: {{sessions: {_flow(_protocols(found))}}}",
            "    deps:",
            "      segments: segment.segments",
            "      sessions: ingest.sessions",
        ]
        if has_axis:
            lines.append("      axis: axis.coefficients")
        if "acc_triad" in kinds:
            lines += [
                "      acc_triad: acc_triad.coefficients",
                "      acc_covariance: acc_triad.covariance",
            ]
        report_deps += [
            "      gyr_coefficients: gyr_triad.coefficients",
            "      gyr_residuals: gyr_triad.residuals",
        ]
        required.append("gyr_coefficients")
        fleet_roles["gyr_coefficients"] = "gyr_triad.coefficients"
    for kind in rotation:
        fit = FITS[kind]
        found = by_kind[kind]
        what = (
            "six poses and three known turns"
            if kind == "ferraris"
            else "poses in any orientation joined by free rotations"
        )
        lines += [
            "",
            f"  # {fit.label} calibration of both triads ({what}): {_names(found)}",
            f"  {kind}:",
            f"    uses: {fit.uses}",
            "    foreach: units",
            f"    params: {{sessions: {_flow(_protocols(found))}}}",
            "    deps: {samples: ingest.samples, segments: segment.segments, sessions: ingest.sessions}",
        ]
        report_deps.append(f"      {fit.role}: {kind}.coefficients")
        required.append(fit.role)
        for role in ("acc_coefficients", "gyr_coefficients"):
            if role not in fleet_roles:
                fleet_roles[role] = f"{kind}.coefficients"
                break
    if has_thermal:
        ramp = _protocols(by_kind.get("thermal", []))
        methods = thermal_methods or [FITS["thermal"].method]
        lines += ["", "  # temperature model of biases and scales"]
        if ramp:
            lines.append(
                f"  # from the up/down poses of each thermal session: {_names(by_kind['thermal'])}"
            )
        if thermal_methods:
            lines.append(
                f"  # from the {', '.join(thermal_methods)} calibrations at several temperatures"
            )
        lines += [
            "  thermal:",
            "    uses: thermal.fit",
            "    foreach: units",
            f"    params: {{methods: {_flow(methods)}, ramp_sessions: {_flow(ramp)}}}",
            "    deps:",
            "      sessions: ingest.sessions",
            "      segments: segment.segments",
        ]
        # thermal.fit stacks every coefficient input it is given, whatever the role's name
        lines += [f"      {role}: {ref}" for role, ref in sorted(fleet_roles.items())]
        report_deps += ["      thermal: thermal.thermal", "      thermal_status: thermal.status"]
        required.append("thermal")
    lines += [
        "",
        f"  # the calibration certificate: it certifies the {method} coefficients and fails a unit",
        "  # that lacks any required input",
        "  report:",
        "    uses: report.unit",
        "    foreach: units",
        f"    params: {{method: {method}, required_inputs: {_flow(required)}}}",
        "    deps:",
        *report_deps,
        "    outs:",
        "      html: reports/{unit}.html",
    ]
    # the calibration file holds a triad method's coefficients (not per-axis fits alone)
    if method in ("triad_lm", "ferraris", "handheld") and _registered("calibration.file"):
        lines += [
            "",
            f"  # the unit's calibration file of the certified method ({method}): what",
            "  # `strapcal apply`, `strapcal export UNIT` and `strapcal export FILE` read",
            "  calibration:",
            "    uses: calibration.file",
            "    foreach: units",
            f"    params: {{method: {method}}}",
            "    deps:",
            "      sessions: ingest.sessions",
            *[
                line
                for line in report_deps
                if "_coefficients:" in line or line.strip().startswith("thermal:")
            ],
            *_conversion_deps(report_deps),
            "    outs:",
            "      calibration: reports/{unit}.cal.json",
        ]
    audit_methods = sorted({FITS[k].method for k in kinds if k != "thermal"} | {"axis_linear"})
    lines += [
        "",
        "  # every unit's calibrations in one table, the drift audit and the fleet report",
        "  registry:",
        "    uses: fleet.registry",
        "    collect: units",
        "    deps:",
        "      sessions: ingest.sessions",
        "      # (the registry takes every calibration given, whatever the role's name)",
        *[f"      {role}: {ref}" for role, ref in sorted(fleet_roles.items())],
        "",
        "  audit:",
        "    uses: fleet.audit",
        "    collect: units",
        f"    params: {{methods: {_flow(audit_methods)}}}",
        "    deps: {registry: registry.registry"
        + (", thermal: thermal.thermal}" if has_thermal else "}"),
        "",
        "  fleet_report:",
        "    uses: report.fleet",
        "    collect: units",
        f"    params: {{method: {method}, required_inputs: {_flow(required)}}}",
        "    deps:",
        "      sessions: ingest.sessions",
        *[line for line in report_deps if "coefficients" in line],
        "      audit: audit.audit",
        "    outs:",
        "      html: reports/fleet.html",
    ]
    return "\n".join(lines) + "\n"


#: Fit stages that publish the conversion their parameters perturb (output ``conversions``).
_CONVERTING = ("fit.acc_triad", "fit.gyr_triad", "fit.ferraris", "fit.handheld")


def _conversion_deps(report_deps: list[str]) -> list[str]:
    """The ``acc_conversions``/``gyr_conversions`` deps of the calibration stage: the
    conversions output of the stage that gives each sensor's coefficients."""
    out: list[str] = []
    for line in report_deps:
        role, _, target = line.strip().partition(": ")
        stage, _, output = target.partition(".")
        if output != "coefficients" or not role.endswith("_coefficients"):
            continue
        kind = role.removesuffix("_coefficients")
        if kind in ("acc", "gyr"):
            out.append(f"      {kind}_conversions: {stage}.conversions")
        elif kind in ("ferraris", "handheld"):
            out += [
                f"      acc_conversions: {stage}.conversions",
                f"      gyr_conversions: {stage}.conversions",
            ]
    return list(dict.fromkeys(out))
