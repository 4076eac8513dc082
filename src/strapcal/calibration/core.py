"""The calibration of one session, shared by the pipeline stages and the one-shot command.

Pure functions: tables and arrays in, :class:`~strapcal.calibration.result.SensorResult` out; no
I/O. The stages (``fit.acc_triad``, ``fit.gyr_triad``, ``fit.ferraris``, ``fit.handheld``) and
:func:`strapcal.api.calibrate_file` (``strapcal calibrate``) are thin adapters over these, so the
same recording gives the same coefficients and standard errors on both paths.

* :func:`session_conversions` -- which per-axis conversion a session's parameters perturb: the
  per-axis fits, the sensor model, the SI unit, or (raw counts of an unknown sensor) the data.
* :func:`acc_triad`, :func:`gyr_triad` -- the triad fits of Tables 2 and 4 on segment means.
* :func:`ferraris`, :func:`handheld` -- both triads without a rate table, from raw samples.
* :func:`calibrate_session` -- one recording end to end, choosing the method from its protocol.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np
import polars as pl
from numpy.typing import NDArray

from strapcal.calibration.conversion import (
    Conversion,
    Sensor,
    axis_conversion,
    session_conversions,
)
from strapcal.calibration.result import Residuals, SensorResult
from strapcal.calibration.site import Site
from strapcal.errors import ConfigError, FitError
from strapcal.fit.triad import TriadFit, norm_residual_keep
from strapcal.models import ACC_PARAMS, GYR_PARAMS
from strapcal.protocols.model import Protocol, Tolerances
from strapcal.schemas import ACC, AXES, GYR
from strapcal.segment.select import usable_segments

__all__ = [
    "ROTATION_METHODS",
    "TRIAD_METHODS",
    "ConvertedMeans",
    "SessionCalibration",
    "acc_triad",
    "axis_conversion",
    "calibrate_session",
    "converted_means",
    "data_acc_conversion",
    "ferraris",
    "from_triad",
    "gravity_reference",
    "gyr_triad",
    "handheld",
    "norm_residual_keep",
    "nonlinearity_axes",
    "rotation_method",
    "segment_means",
    "session_conversions",
]

Array = NDArray[np.float64]
TRIAD_METHODS = ("triad_lm", "paper_one_step")
ROTATION_METHODS = ("handheld", "ferraris")

#: ``nonlinearity="auto"``: an axis's ``S_nl`` is estimated when some pose drives it beyond this
#: fraction of gravity on both sides (a quadratic term needs both signs to part from a bias and
#: a scale); else it is held at 0.
NONLINEARITY_REACH_G = 0.7
Nonlinearity = Literal["auto", "fit", "fix"]

# --------------------------------------------------------------------------- conversions


def data_acc_conversion(raw_means: Array, *, raw_unit: str, site: Site) -> Conversion:
    """Per-axis accelerometer conversion from the static poses themselves: the ellipsoid through
    their raw means (:func:`strapcal.fit.ellipsoid.fit_ellipsoid`; no prior needed).

    Raises
    ------
    FitError
        Fewer than 9 poses, or poses that do not span all directions.
    """
    from strapcal.fit.ellipsoid import fit_ellipsoid

    n = int(raw_means.shape[0])
    if n < 9:
        raise FitError(
            f"{n} usable static poses: the accelerometer conversion from raw counts needs at "
            "least 9 in varied orientations (better 20-40)"
        )
    start = fit_ellipsoid(x=raw_means, radius=site.gravity, shape="full").start()
    return Conversion.of(
        "acc",
        offset=start.offset,
        scale=start.scale,
        raw_unit=raw_unit,
        source=f"data: ellipsoid through {n} static poses",
    )


def _data_acc(static: pl.DataFrame, *, raw_unit: str, site: Site, what: str) -> Conversion:
    raw, _ = segment_means(static, "acc")
    try:
        return data_acc_conversion(raw, raw_unit=raw_unit, site=site)
    except FitError as exc:
        raise FitError(f"{what}: {exc}") from None


def data_gyr_rest(samples: pl.DataFrame, static: pl.DataFrame, *, raw_unit: str) -> Conversion:
    """A gyro conversion with the rest level of the static poses as offset and a provisional
    scale of one raw unit per deg/s (the scale itself comes from the rotations)."""
    xg = samples.select(list(GYR)).to_numpy().astype(np.float64)
    idx = np.concatenate(
        [np.arange(a, b) for a, b in static.select(["i_start", "i_end"]).iter_rows()]
    )
    rest = np.median(xg[idx], axis=0)
    return Conversion.of(
        "gyr", offset=rest, scale=1.0, raw_unit=raw_unit, source="data: rest level of the poses"
    )


def refined_conversion(result: SensorResult, *, source: str) -> Conversion:
    """The per-axis conversion that absorbs a fit's per-axis bias and scale perturbation.

    With ``F_o = u (x - o) / s`` (``u`` = g0 for the accelerometer, 1 for the gyro) the fitted
    bias ``b`` and scale ``dS`` of Eq. (14)/(15) move the conversion to ``o' = o - b s / u``,
    ``s' = s (1 + dS)``; a fit relative to ``(o', s')`` has ``b = dS = 0`` (to first order in the
    misalignments), the rest unchanged. This is how a provisional conversion made from the data
    becomes the one the stated parameters perturb.
    """
    from strapcal.models import G0

    conv = result.conversion
    unit = G0 if result.sensor == "acc" else 1.0
    vec = result.vector
    b, ds = (vec[3:6], vec[6:9]) if result.sensor == "acc" else (vec[6:9], vec[9:12])
    return Conversion.of(
        result.sensor,
        offset=conv.offset_array - b * conv.scale_array / unit,
        scale=conv.scale_array * (1.0 + ds),
        raw_unit=conv.raw_unit,
        source=source,
    )


# --------------------------------------------------------------------------- segment means


def segment_means(seg: pl.DataFrame, sensor: Sensor) -> tuple[Array, Array]:
    """Raw segment means of ``sensor`` and their standard errors ``std / sqrt(n_eff)`` (null or
    below 1 counts as 1)."""
    cols = ACC if sensor == "acc" else GYR
    neff = "n_eff_acc" if sensor == "acc" else "n_eff_gyr"
    mean = seg.select([f"mean_{c}" for c in cols]).to_numpy().astype(np.float64)
    std = seg.select([f"std_{c}" for c in cols]).to_numpy().astype(np.float64)
    n_eff = np.maximum(seg[neff].fill_null(1.0).to_numpy().astype(np.float64), 1.0)
    flat = ~(std > 0)  # zero (or NaN) spread: a constant channel would get infinite weight
    if np.any(flat):
        rows, axes = np.nonzero(flat)
        axis = cols[int(axes[0])]
        bad = [int(r) for r in rows[axes == axes[0]]]
        names = [_segment_name(seg, r) for r in bad[:4]] + (
            [f"{len(bad) - 4} more"] if len(bad) > 4 else []
        )
        raise FitError(
            f"{len(bad)} segment{'s' if len(bad) != 1 else ''} ({', '.join(names)}) "
            f"{'have' if len(bad) != 1 else 'has'} zero spread on {axis}: the channel is "
            "constant there (clipped at a rail, or stuck); declare the sensor's rails (a sensor "
            "model, or --bits/--signed) so such segments are rejected as saturated, or leave "
            "those poses out"
        )
    return mean, std / np.sqrt(n_eff)[:, None]


def _segment_name(seg: pl.DataFrame, row: int) -> str:
    """``session/label`` (or ``session/#id``) of segment ``row`` for messages."""
    rec = seg.row(row, named=True)
    label = rec.get("label") or f"#{rec.get('segment_id', row)}"
    return f"{rec['session']}/{label}" if rec.get("session") else str(label)


@dataclass(frozen=True)
class ConvertedMeans:
    """Segment means of one sensor, raw and converted (``F_o`` m/s^2 or ``w_o`` deg/s), with
    standard errors, and the conversion used."""

    raw: Array
    raw_se: Array
    value: Array
    sigma: Array
    conversion: Conversion


def converted_means(seg: pl.DataFrame, conversion: Conversion) -> ConvertedMeans:
    """The segment means of ``conversion.sensor`` converted (Eq. 10 / 17)."""
    raw, raw_se = segment_means(seg, conversion.sensor)
    return ConvertedMeans(
        raw=raw,
        raw_se=raw_se,
        value=conversion.to_physical(raw),
        sigma=conversion.sigma_to_physical(raw_se),
        conversion=conversion,
    )


def mean_temp(seg: pl.DataFrame) -> float | None:
    """Mean ``temp_c`` of the segments, ``None`` without any."""
    if "temp_c" not in seg.columns:
        return None
    t = seg["temp_c"].drop_nulls()
    return float(t.mean()) if t.len() else None  # type: ignore[arg-type]


# --------------------------------------------------------------------------- triad fits


def from_triad(
    fit: TriadFit,
    conversion: Conversion,
    *,
    temp_c: float | None = None,
    method: str | None = None,
    notes: Sequence[str] = (),
) -> SensorResult:
    """A :class:`SensorResult` of a triad fit."""
    return SensorResult(
        sensor=fit.sensor,
        method=method or fit.method,
        params=dict(fit.params),
        se=dict(fit.se),
        observable=dict(fit.observable),
        vector=np.asarray(fit.vector, dtype=np.float64),
        residuals=Residuals(
            kind=fit.residual_kind,
            rms_before=fit.residual_rms_before,
            rms_after=fit.residual_rms_after,
            chi2_reduced=fit.chi2_reduced,
            rank=fit.rank,
            condition_number=fit.condition_number,
            n_iter=fit.n_iter,
            converged=fit.converged,
        ),
        conversion=conversion,
        cov=np.asarray(fit.cov, dtype=np.float64),
        cov_names=tuple(fit.cov_names),
        notes=(*fit.notes, *notes),
        temp_c=temp_c,
    )


def _require_converged(result: SensorResult, what: str) -> None:
    if result.residuals.converged is False:
        raise FitError(
            f"{what}: the {result.sensor} {result.method} fit did not converge after "
            f"{result.residuals.n_iter} iterations; check the segments (strapcal calibrate --json "
            "lists them) or the conversion"
        )


@dataclass(frozen=True)
class TriadOutcome:
    """A triad fit with the segment means it was made from (for residual rows)."""

    result: SensorResult
    fit: TriadFit
    means: ConvertedMeans
    segments: pl.DataFrame


def acc_triad(
    seg: pl.DataFrame,
    *,
    conversion: Conversion | None,
    site: Site,
    methods: Sequence[str] = TRIAD_METHODS,
    raw_unit: str = "counts",
    what: str = "acc triad",
) -> list[TriadOutcome]:
    """Eq. (14) fits of the usable static segments ``seg`` (one per method).

    Commanded gravity directions (``cmd_g*``) are used where every pose has one. Without a
    ``conversion`` (raw counts of an unknown sensor) it comes from the poses themselves
    (:func:`data_acc_conversion`).
    """
    from strapcal.fit.triad import fit_acc_triad

    static = usable_segments(seg, "static")
    if static.height == 0:
        raise FitError(f"{what}: no accepted static segment")
    if conversion is None:
        conversion = _data_acc(static, raw_unit=raw_unit, site=site, what=what)
    means = converted_means(static, conversion)
    g_dir = static.select(["cmd_gx", "cmd_gy", "cmd_gz"]).to_numpy().astype(np.float64)
    g_dir_arg = g_dir if np.all(np.isfinite(g_dir)) else None
    return _each_method(
        methods,
        lambda m: fit_acc_triad(
            means.value, sigma=means.sigma, g_local=site.gravity, method=m, g_dir=g_dir_arg
        ),
        conversion=conversion,
        means=means,
        segments=static,
        what=what,
    )


def _each_method(
    methods: Sequence[str],
    fit_one: Callable[[Any], TriadFit],
    *,
    conversion: Conversion,
    means: ConvertedMeans,
    segments: pl.DataFrame,
    what: str,
) -> list[TriadOutcome]:
    """One triad fit per method, each a :class:`TriadOutcome`; a fit's failure or
    non-convergence is a :class:`FitError` starting with ``what``."""
    temp = mean_temp(segments)
    out: list[TriadOutcome] = []
    for method in methods:
        try:
            fit = fit_one(method)
        except FitError as exc:
            raise FitError(f"{what}: {exc}") from None
        result = from_triad(fit, conversion, temp_c=temp)
        _require_converged(result, what)
        out.append(TriadOutcome(result=result, fit=fit, means=means, segments=segments))
    return out


def gravity_reference(acc: SensorResult, f_acc: ConvertedMeans) -> dict[str, Any]:
    """What :func:`strapcal.fit.triad.fit_gyr_triad` needs of the calibrated gravity during the
    rate plateaus: the calibrated accelerometer means, their noise, and the Jacobian and
    covariance over the accelerometer parameters ``acc`` estimated."""
    from strapcal.fit.residuals import acc_forward_jacobian
    from strapcal.models import acc_forward

    idx = [acc.names.index(n) for n in acc.cov_names]
    return {
        "gravity": acc_forward(acc.vector, f_acc.value),  # Eq. (14)
        "gravity_sigma": np.maximum(f_acc.sigma, 1e-12),
        "gravity_jac": acc_forward_jacobian(acc.vector, f_acc.value)[:, :, idx],
        "gravity_param_cov": acc.cov,
    }


def gyr_triad(
    seg: pl.DataFrame,
    *,
    conversion: Conversion,
    acc: SensorResult | None,
    methods: Sequence[str] = TRIAD_METHODS,
    residual: Literal["auto", "norm", "vector"] = "auto",
    what: str = "gyr triad",
) -> list[TriadOutcome]:
    """Eq. (15) fits of the usable rate plateaus ``seg`` against their commanded rates, with the
    accelerometer fit ``acc`` (same or another session) as the gravity reference."""
    from strapcal.fit.triad import fit_gyr_triad

    rate = usable_segments(seg, "rate")
    if rate.height == 0:
        raise FitError(f"{what}: no accepted rate plateau")
    means = converted_means(rate, conversion)
    w_ref = rate.select(["cmd_wx", "cmd_wy", "cmd_wz"]).to_numpy().astype(np.float64)
    if not np.all(np.isfinite(w_ref)):
        raise FitError(
            f"{what}: rate plateaus without a commanded rate vector (cmd_w*): use a rate-table "
            "protocol"
        )
    gkw: dict[str, Any] = {}
    if acc is not None:
        gkw = gravity_reference(acc, converted_means(rate, acc.conversion))
    return _each_method(
        methods,
        lambda m: fit_gyr_triad(
            means.value, sigma=means.sigma, w_ref=w_ref, method=m, residual=residual, **gkw
        ),
        conversion=conversion,
        means=means,
        segments=rate,
        what=what,
    )


# --------------------------------------------------------------------------- rotations


def _raw(samples: pl.DataFrame, sensor: Sensor) -> Array:
    return samples.select(list(ACC if sensor == "acc" else GYR)).to_numpy().astype(np.float64)


def ferraris(
    samples: pl.DataFrame,
    segments: pl.DataFrame,
    protocol: Protocol,
    *,
    acc_conversion: Conversion | None,
    gyr_conversion: Conversion | None,
    site: Site,
    sample_rate_hz: float,
    angle_tol: float = 0.1,
    raw_units: tuple[str, str] = ("counts", "counts"),
    what: str = "ferraris",
) -> tuple[SensorResult, SensorResult]:
    """Both triads from six poses and three known-angle rotations (Ferraris et al.).

    ``samples`` are the session's samples in time order (the segments' ``i_start``/``i_end``
    index them). A ``None`` conversion (raw counts of an unknown sensor) comes from the data:
    a provisional one (accelerometer: offset the mean of the six poses, scale half the up/down
    difference of each axis; gyro: the rest level and each turn's integral about its axis over the
    known angle, so the protocol's turning direction fixes each axis's polarity) is refined by a first
    closed-form fit (:func:`refined_conversion`), and the fit is made again relative to it.
    """
    from strapcal.fit.ferraris import FERRARIS_POSES
    from strapcal.fit.ferraris import ferraris_sections as sections_of

    accepted = segments.filter(pl.col("rejected").is_null()).sort("t_start")
    sections, angle, missing = sections_of(accepted, protocol)
    if missing:
        raise FitError(
            f"{what}: no accepted segment for the Ferraris step {missing[0]!r} "
            f"({len(sections)} of 9 found); check the recording follows the protocol's order"
        )
    kw: dict[str, Any] = {
        "site": site, "sample_rate_hz": sample_rate_hz, "angle_tol": angle_tol, "what": what,
        "tolerances": protocol.tolerances,
    }  # fmt: skip
    if acc_conversion is not None and gyr_conversion is not None:
        return _ferraris_fit(
            samples, accepted, sections, angle, acc_conversion, gyr_conversion, **kw
        )
    xa, xg = _raw(samples, "acc"), _raw(samples, "gyr")
    poses = {k: xa[slice(*sections[k])].mean(axis=0) for k in FERRARIS_POSES}
    rest = np.median(np.vstack([xg[slice(*sections[k])] for k in FERRARIS_POSES]), axis=0)
    acc_p = acc_conversion or Conversion.of(
        "acc",
        offset=np.mean(list(poses.values()), axis=0),
        scale=[(poses[f"{a}_p"][j] - poses[f"{a}_a"][j]) / 2.0 for j, a in enumerate(AXES)],
        raw_unit=raw_units[0],
        source="provisional",
    )
    # each turn integrated in raw units against its known angle: raw units per deg/s of its axis
    # (signed: with no model, the protocol's turning direction fixes each axis's polarity)
    scale = [
        float((xg[slice(*sections[f"{a}_rot"]), j] - rest[j]).sum() / sample_rate_hz / angle)
        for j, a in enumerate(AXES)
    ]
    gyr_p = gyr_conversion or Conversion.of(
        "gyr", offset=rest, scale=scale, raw_unit=raw_units[1], source="provisional"
    )
    a0, g0 = _ferraris_fit(samples, accepted, sections, angle, acc_p, gyr_p, **kw)
    acc_c = acc_conversion or refined_conversion(a0, source="data: the six Ferraris poses")
    gyr_c = gyr_conversion or refined_conversion(
        g0, source="data: rest level and the three known turns"
    )
    return _ferraris_fit(samples, accepted, sections, angle, acc_c, gyr_c, **kw)


def _ferraris_fit(
    samples: pl.DataFrame,
    accepted: pl.DataFrame,
    sections: dict[str, tuple[int, int]],
    angle: float,
    acc_conversion: Conversion,
    gyr_conversion: Conversion,
    *,
    site: Site,
    sample_rate_hz: float,
    angle_tol: float,
    tolerances: Tolerances,
    what: str,
) -> tuple[SensorResult, SensorResult]:
    from strapcal.fit.ferraris import FERRARIS_POSES, FERRARIS_ROTATIONS, fit_ferraris
    from strapcal.models import acc_forward

    f_o = acc_conversion.to_physical(_raw(samples, "acc"))  # Eq. (10)
    w_o = gyr_conversion.to_physical(_raw(samples, "gyr"))  # Eq. (17)
    try:
        fit = fit_ferraris(
            acc=f_o,
            gyr=w_o,
            sections=sections,
            sample_rate_hz=sample_rate_hz,
            g_local=site.gravity,
            expected_angle_deg=angle,
            angle_tol=angle_tol,
            pose_tol_deg=tolerances.pose_deg,
            turn_tol_deg=tolerances.turn_deg,
        )
    except FitError as exc:
        raise FitError(f"{what}: {exc}") from None
    acc_obs = np.asarray(fit.acc_observable, dtype=bool)
    acc_vec = np.where(acc_obs, fit.acc_params, 0.0)  # S_nl held at 0
    poses = np.array([f_o[slice(*sections[k])].mean(axis=0) for k in FERRARIS_POSES])
    norm_before = np.linalg.norm(poses, axis=1) - site.gravity
    norm_after = np.linalg.norm(acc_forward(acc_vec, poses), axis=1) - site.gravity
    angles = np.array([fit.angles_deg[k] for k in FERRARIS_ROTATIONS])
    temp = mean_temp(accepted)

    def table(
        names: tuple[str, ...], val: Array, se: Array, obs: NDArray[np.bool_]
    ) -> tuple[dict[str, float | None], dict[str, float | None], dict[str, bool]]:
        ok = [bool(o) for o in obs]
        return (
            {n: (float(val[j]) if ok[j] else None) for j, n in enumerate(names)},
            {
                n: (float(se[j]) if ok[j] and np.isfinite(se[j]) else None)
                for j, n in enumerate(names)
            },
            {n: ok[j] for j, n in enumerate(names)},
        )

    acc_idx = [int(i) for i in np.flatnonzero(acc_obs)]
    a_p, a_s, a_o = table(ACC_PARAMS, fit.acc_params, fit.acc_se, acc_obs)
    g_p, g_s, g_o = table(GYR_PARAMS, fit.gyr_params, fit.gyr_se, np.ones(12, dtype=bool))
    acc = SensorResult(
        sensor="acc",
        method="ferraris",
        params=a_p,
        se=a_s,
        observable=a_o,
        vector=acc_vec,
        residuals=Residuals(
            kind="norm",
            rms_before=float(np.sqrt(np.mean(norm_before**2))),
            rms_after=float(np.sqrt(np.mean(norm_after**2))),
            chi2_reduced=fit.acc_misfit.chi2_reduced,
            rank=int(acc_obs.sum()),
            condition_number=float(np.linalg.cond(fit.acc_box)),
            n_iter=1,
            converged=None,
        ),
        conversion=acc_conversion,
        cov=fit.cov[np.ix_(acc_idx, acc_idx)],
        cov_names=tuple(ACC_PARAMS[i] for i in acc_idx),
        notes=(
            "closed form over the six poses; S_nl not observable (held at 0)",
            fit.acc_misfit.note(),
            f"model error: pose tolerance {tolerances.pose_deg:g} deg rms in the covariance",
        ),
        temp_c=temp,
    )
    gyr = SensorResult(
        sensor="gyr",
        method="ferraris",
        params=g_p,
        se=g_s,
        observable=g_o,
        vector=np.asarray(fit.gyr_params, dtype=np.float64),
        residuals=Residuals(
            kind="rotation_angle_deg",
            rms_before=float(np.sqrt(np.mean((angles - angle) ** 2))),
            rms_after=None,
            chi2_reduced=fit.gyr_misfit.chi2_reduced,
            rank=12,
            condition_number=float(np.linalg.cond(fit.gyr_box)),
            n_iter=1,
            converged=None,
        ),
        conversion=gyr_conversion,
        cov=fit.cov[12:, 12:],
        cov_names=GYR_PARAMS,
        notes=(
            "closed form: three rotations determine the 3x3 gyro map exactly (no residual, zero "
            f"degrees of freedom): its se holds the noise and the declared turn tolerance "
            f"{tolerances.turn_deg:g} deg and pose tolerance {tolerances.pose_deg:g} deg",
            fit.gyr_misfit.note(),
            "integrated angles "
            + ", ".join(f"{k} {fit.angles_deg[k]:.2f}" for k in FERRARIS_ROTATIONS)
            + f" deg (expected {angle:.0f}) at {sample_rate_hz:.6g} Hz",
        ),
        temp_c=temp,
    )
    return acc, gyr


def handheld(
    samples: pl.DataFrame,
    segments: pl.DataFrame,
    *,
    acc_conversion: Conversion | None,
    gyr_conversion: Conversion | None,
    site: Site,
    gyr_rails: tuple[float, float] | None = None,
    nonlinearity: Nonlinearity = "auto",
    require_gyro: bool = True,
    raw_units: tuple[str, str] = ("counts", "counts"),
    what: str = "handheld",
) -> tuple[SensorResult, SensorResult]:
    """Both triads from static poses in unknown orientations and the free rotations between
    them (Tedaldi et al.; :func:`strapcal.fit.handheld.fit_handheld`).

    ``gyr_rails`` are the gyro's declared output rails (raw units): a motion with a sample on
    them cannot be integrated and is dropped. Undeclared rails are never guessed.

    A ``None`` conversion (raw counts of an unknown sensor) comes from the data: the
    accelerometer's from the ellipsoid through the poses (:func:`data_acc_conversion`); the
    gyro's offset from its rest level and its per-axis scale from a first joint fit whose gyro
    unit is unknown (the scale search of :func:`~strapcal.fit.handheld.fit_handheld`), after which
    the fit is made again relative to that conversion, so the stated parameters and standard
    errors are perturbations of it as with a declared one.

    With ``require_gyro=False`` a gyro the rotations cannot determine leaves the accelerometer
    result standing; the gyro result then has no determined parameter and its reason in
    ``notes`` (first line).

    ``nonlinearity``: ``fit`` estimates the accelerometer's ``S_nl`` (Eq. 14), ``fix`` holds it
    at 0, ``auto`` (default) estimates it on every axis the poses drive to both sides
    (:func:`nonlinearity_axes`) and holds it at 0, with a note, on the others.
    """
    static = usable_segments(segments, "static")
    if static.height == 0:
        raise FitError(f"{what}: no accepted static segment")
    if acc_conversion is None:
        acc_conversion = _data_acc(static, raw_unit=raw_units[0], site=site, what=what)
    xa, xg = _raw(samples, "acc"), _raw(samples, "gyr")
    sat = None
    if gyr_rails is not None and np.all(np.isfinite(gyr_rails)):
        lo, hi = gyr_rails
        sat = np.any((xg <= lo) | (xg >= hi), axis=1)
    f_o = acc_conversion.to_physical(xa)  # Eq. (10)
    held = _held_nonlinearity(nonlinearity, static, acc_conversion, site)
    run = _HandheldRun(
        t=samples["t"].to_numpy().astype(np.float64),
        f_o=f_o,
        xg=xg,
        static=static.select(["i_start", "i_end"]).to_numpy().astype(np.int64),
        site=site,
        saturated=sat,
        acc_fixed=held,
        require_gyro=require_gyro,
        what=what,
    )
    if gyr_conversion is None:
        rest = data_gyr_rest(samples, static, raw_unit=raw_units[1])
        first = run(rest, unit_known=False)
        if first.gyr_reason is not None:
            gyr_conversion = rest
            fit = first
        else:
            _, provisional = _handheld_results(first, static, acc_conversion, rest, what)
            gyr_conversion = refined_conversion(
                provisional,
                source=f"data: rest level and scale from {first.n_motions} rotations",
            )
            fit = run(gyr_conversion, unit_known=True)
    else:
        fit = run(gyr_conversion, unit_known=True)
    acc, gyr = _handheld_results(fit, static, acc_conversion, gyr_conversion, what)
    if nonlinearity == "auto" and held:
        axes = ", ".join(n[-1] for n in held)
        acc = replace(
            acc,
            notes=(
                *acc.notes,
                f"S_nl held at 0 on axis {axes}: the poses do not drive it to both sides "
                f"(beyond {NONLINEARITY_REACH_G:g} g)",
            ),
        )
    return acc, gyr


def nonlinearity_axes(f_o: Array, *, gravity: float) -> tuple[str, ...]:
    """The axes (``x``, ``y``, ``z``) whose pose means ``f_o`` (m/s^2) reach beyond
    :data:`NONLINEARITY_REACH_G` g on both sides."""
    reach = NONLINEARITY_REACH_G * gravity
    return tuple(
        a
        for j, a in enumerate(AXES)
        if f_o.shape[0] and f_o[:, j].max() > reach and f_o[:, j].min() < -reach
    )


def _held_nonlinearity(
    nonlinearity: Nonlinearity, static: pl.DataFrame, conv: Conversion, site: Site
) -> dict[str, float]:
    if nonlinearity not in ("auto", "fit", "fix"):
        raise ConfigError(f"nonlinearity {nonlinearity!r}: use auto, fit or fix")
    if nonlinearity == "fit":
        return {}
    if nonlinearity == "fix":
        return {f"S_nl_{a}": 0.0 for a in AXES}
    raw, _ = segment_means(static, "acc")
    free = nonlinearity_axes(conv.to_physical(raw), gravity=site.gravity)
    return {f"S_nl_{a}": 0.0 for a in AXES if a not in free}


@dataclass(frozen=True)
class _HandheldRun:
    """One call of :func:`strapcal.fit.handheld.fit_handheld` for a given gyro conversion."""

    t: Array
    f_o: Array
    xg: Array
    static: NDArray[np.int64]
    site: Site
    saturated: NDArray[np.bool_] | None
    acc_fixed: dict[str, float]
    require_gyro: bool
    what: str

    def __call__(self, conv: Conversion, *, unit_known: bool) -> Any:
        from strapcal.fit.handheld import fit_handheld

        try:
            return fit_handheld(
                t=self.t,
                f_o=self.f_o,
                w_o=conv.to_physical(self.xg),  # Eq. (17)
                static=self.static,
                g_local=self.site.gravity,
                saturated=self.saturated,
                acc_fixed=self.acc_fixed or None,
                w_unit_per_dps=1.0 if unit_known else None,
                require_gyro=self.require_gyro,
            )
        except FitError as exc:
            raise FitError(f"{self.what}: {exc}") from None


def _handheld_results(
    fit: Any,
    static: pl.DataFrame,
    acc_conversion: Conversion,
    gyr_conversion: Conversion,
    what: str,
) -> tuple[SensorResult, SensorResult]:
    from strapcal.models import GYR_UOM

    temp = mean_temp(static)
    acc = from_triad(fit.acc, acc_conversion, temp_c=temp, method="handheld")
    dropped = tuple(f"motion after pose {k} dropped: {why}" for k, why in fit.dropped)
    reason = (fit.gyr_reason,) if fit.gyr_reason is not None else ()
    gyr = SensorResult(
        sensor="gyr",
        method="handheld",
        params=dict(fit.gyr_params),
        se=dict(fit.gyr_se),
        observable=dict(fit.gyr_observable),
        vector=np.asarray(fit.gyr_vector, dtype=np.float64),
        residuals=Residuals(
            kind="gravity_direction_deg",
            rms_before=None,
            rms_after=fit.residual_rms_deg,
            chi2_reduced=fit.chi2_reduced,
            rank=fit.rank,
            condition_number=fit.condition,
            n_iter=fit.n_iter,
            converged=fit.converged,
        ),
        conversion=gyr_conversion,
        notes=(
            *reason,
            f"{fit.n_motions} motions between {fit.n_poses} poses; residual: angle between "
            "the integrated and the observed gravity direction, deg",
            *fit.notes,
            *dropped,
        ),
        temp_c=temp,
    )
    assert set(GYR_UOM) == set(gyr.params)
    if fit.gyr_reason is None:
        _require_converged(gyr, what)
    return acc, gyr


def rotation_method(protocol: Protocol) -> str | None:
    """``ferraris`` when the protocol has the Ferraris step labels, ``handheld`` when it has
    free rotations and no rate plateaus, else ``None`` (rate-table and static protocols)."""
    from strapcal.fit.ferraris import FERRARIS_POSES, FERRARIS_ROTATIONS

    labels = {s.label for s in protocol.steps}
    kinds = {s.kind for s in protocol.steps}
    if set(FERRARIS_POSES + FERRARIS_ROTATIONS) <= labels:
        return "ferraris"
    if "rotation" in kinds and "rate" not in kinds:
        return "handheld"
    return None


# --------------------------------------------------------------------------- one session


@dataclass(frozen=True)
class SessionCalibration:
    """Every fit of one recording: ``results[(sensor, method)]``, the method reported first, the
    conversions used and why the gyro was not calibrated (``None`` when it was)."""

    results: dict[tuple[str, str], SensorResult]
    method: str
    conversions: dict[str, Conversion]
    gyro_reason: str | None = None


def calibrate_session(
    samples: pl.DataFrame,
    segments: pl.DataFrame,
    protocol: Protocol,
    *,
    site: Site,
    acc_conversion: Conversion | None,
    gyr_conversion: Conversion | None,
    sample_rate_hz: float,
    method: str | None = None,
    gyr_rails: tuple[float, float] | None = None,
    nonlinearity: Nonlinearity = "auto",
    acc_raw_unit: str = "counts",
    gyr_raw_unit: str = "counts",
    rate_segments: pl.DataFrame | None = None,
    require_gyro: bool = True,
    what: str = "",
) -> SessionCalibration:
    """Calibrate one recording (see the module docstring).

    ``method`` defaults to the protocol's rotation method (``ferraris``/``handheld``) or
    ``triad_lm``. ``gyr_rails`` are the gyro's declared rails (a sensor model's, or a declared
    converter width), against which motions are judged saturated; never guessed. ``rate_segments`` are rate plateaus of a separate rate-table recording (already
    detected) for the gyro triad. ``None`` conversions come from the data (the gyro's only with
    the hand-held and Ferraris methods). With ``require_gyro=False`` a hand-held recording whose rotations
    cannot determine the gyro still gives the accelerometer, with ``gyro_reason`` set.
    """
    label = what or "calibrate"
    inferred = rotation_method(protocol)
    if method is None:
        method = inferred if inferred is not None and rate_segments is None else "triad_lm"
    if method == "ferraris" and inferred != "ferraris":
        raise ConfigError(
            f"{label}: --method ferraris needs a protocol with the steps x_p .. z_rot; "
            f"{protocol.name!r} has none: use --protocol ferraris"
        )
    if method in ROTATION_METHODS and rate_segments is not None:
        raise ConfigError(
            f"{label}: --method {method} calibrates the gyro from the rotations; drop the "
            "rate-table recording (or use --method triad_lm)"
        )
    convs: dict[str, Conversion] = {}
    results: dict[tuple[str, str], SensorResult] = {}
    if method == "handheld":
        a, g = handheld(
            samples,
            segments,
            acc_conversion=acc_conversion,
            gyr_conversion=gyr_conversion,
            site=site,
            gyr_rails=gyr_rails,
            nonlinearity=nonlinearity,
            require_gyro=require_gyro,
            raw_units=(acc_raw_unit, gyr_raw_unit),
            what=label,
        )
        reason = None if g.determined else (g.notes[0] if g.notes else "not determinable")
        results = {("acc", "handheld"): a}
        if reason is None:
            results[("gyr", "handheld")] = g
        convs = {"acc": a.conversion, "gyr": g.conversion}
        return SessionCalibration(
            results=results, method=method, conversions=convs, gyro_reason=reason
        )
    if method == "ferraris":
        a, g = ferraris(
            samples,
            segments,
            protocol,
            acc_conversion=acc_conversion,
            gyr_conversion=gyr_conversion,
            site=site,
            sample_rate_hz=sample_rate_hz,
            raw_units=(acc_raw_unit, gyr_raw_unit),
            what=label,
        )
        results = {("acc", "ferraris"): a, ("gyr", "ferraris"): g}
        convs = {"acc": a.conversion, "gyr": g.conversion}
        return SessionCalibration(results=results, method=method, conversions=convs)
    if acc_conversion is None:
        acc_conversion = _data_acc(
            usable_segments(segments, "static"), raw_unit=acc_raw_unit, site=site, what=label
        )
    if gyr_conversion is None:
        raise FitError(
            f"{label}: gyro raw unit {gyr_raw_unit!r} has no declared conversion; only the "
            "hand-held and Ferraris methods derive it from the data: declare a sensor model "
            "(--sensor-model)"
        )
    convs = {"acc": acc_conversion, "gyr": gyr_conversion}
    accs = acc_triad(segments, conversion=acc_conversion, site=site, what=label)
    for o in accs:
        results[("acc", o.result.method)] = o.result
    rate_seg = segments if rate_segments is None else rate_segments
    gyro_reason = None
    if usable_segments(rate_seg, "rate").height:
        acc_ref = results[("acc", "triad_lm")]
        for o in gyr_triad(rate_seg, conversion=gyr_conversion, acc=acc_ref, what=label):
            results[("gyr", o.result.method)] = o.result
    elif rate_segments is not None:
        raise FitError(f"{label}: no accepted rate plateau in the gyro recording")
    else:
        gyro_reason = "no rate plateaus"
        if inferred is not None:
            gyro_reason += f": use --method {inferred} to calibrate it from the rotations"
    return SessionCalibration(
        results=results, method=method, conversions=convs, gyro_reason=gyro_reason
    )
