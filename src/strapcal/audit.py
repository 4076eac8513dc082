"""The fleet registry and the drift audit.

Registry
    One long table of every calibration of every unit: ``unit, session, date, temp_c, sensor,
    method, parameter, value, se, uom, source_hash, source`` (:data:`REGISTRY`). Built from the
    coefficient tables of the fit stages and the session metadata. Two rows for the same
    ``(unit, session, sensor, method, parameter)`` contradict each other and are refused, naming
    both sources.

Audit: per-parameter statistics
    Per unit and coefficient (sensor, method, parameter), the latest calibration (by date, then
    session id) is compared with

    - its own history at the same temperature (check ``history``): the ``m`` earlier sessions
      whose calibration temperature is within ``history_temp_tol_c`` of the latest one
      (temperature dependence is the temperature model's business, not drift),
      ``z = (latest - mean(history)) / sigma`` with ``sigma = sqrt(se_latest^2 + s_hist^2 / m)``,
      where ``s_hist`` is the larger of the history's scatter and its stated errors ("sigma" of a
      drift is this standard deviation of ``latest - mean(history)``);
    - its own temperature model (check ``thermal``), out of sample: a temperature polynomial
      fitted to the unit's EARLIER sessions only (every temperature; the latest calibration is
      not one of its points) with the order-selection rule of the ``thermal.fit`` stage
      (:func:`strapcal.thermal.fit_polynomial`: BIC with the chi-square floor, at most
      ``thermal_max_order``, covariance inflated when the scatter exceeds the stated errors),
      predicts the coefficient at a temperature ``T``, and
      ``z = (latest - pred(T)) / sqrt(se_latest^2 + se_pred(T)^2)`` with ``se_pred`` the
      prediction's standard error from that fit. ``T`` is the latest calibration's temperature,
      or ``temp_c`` when given: the latest calibration's value (made at its own temperature) is
      then compared with the earlier sessions' model at ``temp_c``, i.e. "does the latest
      calibration, used as it is, match what the unit's temperature model expects at
      ``temp_c``?" (a unit with a temperature dependence is then flagged for it; the false-alarm
      guarantee below is for the default ``T``). The question answered is "does this unit still
      match its own temperature model?"; a model fitted on all sessions would follow the latest
      point and give an in-sample residual that hides a jump (two quiet simulated units at three
      temperatures: median ``|z|`` 0.39, largest 1.1).

      Temperatures closer than ``history_temp_tol_c`` count as one temperature (the history
      check's notion of "the same temperature"; temperatures are single-linkage grouped). A
      coefficient whose calibrations, latest included, are all at one temperature gets no
      ``thermal`` row. The row is kept but NOT tested (``z`` and ``reference`` null, ``reason``
      starting with ``not tested:``) when the earlier sessions are at one temperature (no model
      to test against) or are fewer than three (two sessions at two temperatures leave no degree
      of freedom for a slope: :func:`~strapcal.thermal.fit_polynomial` would force order 0, a
      constant blind to the temperature dependence), when ``T`` lies more than
      ``history_temp_tol_c`` outside the range of the earlier sessions' temperatures (the audit
      does not extrapolate a temperature model: the polynomial's order was chosen inside the
      range, and its error beyond it is only as good as that choice), when the calibration
      states no temperature, or when the fit gives no finite standard error. Within ``history_temp_tol_c`` of the range the prediction is
      tested with the fit's own (extrapolation) standard error and the reason says by how much
      ``T`` lies outside the range. The ``thermal`` input (the stored model of all sessions) is
      not used for the decision; with ``temp_c`` its value at ``temp_c`` is quoted in the reason,
      marked in-sample.

    Each such row keeps its ``z`` and ``reference`` so the table shows which parameter moved.

Audit: the per-unit decision (family-wise rule)
    A unit has tens of coefficients, so a per-coefficient ``|z| > 2.576`` test with a 1 % rate
    per check flags about one quiet unit in twelve. The decision is therefore taken per unit, with
    a family-wise false-alarm probability ``alpha`` (default 0.01):

    1. The z of one unit, check kind and (sensor, method) are grouped into parameter families of
       the triad model (:mod:`strapcal.models`): ``bias`` (``b_x, b_y, b_z``; per-axis
       ``b_raw_*``), ``scale`` (``dS_*``; per-axis ``S_f_*``), ``misalignment`` (``theta_*``,
       ``phi_*``) and ``nonlinearity`` (``S_nl_*``); any other coefficient is a family of its own.
       Coefficients without a stated standard error (fit diagnostics such as ``R2_x``) are listed
       but not tested: their ``z`` rests on the scatter of a few sessions only.
    2. A family of ``n`` coefficients gives ``X = sum(z_i^2)``, referred to a chi-square
       distribution with ``n`` degrees of freedom: ``p = P(chi2_n > X)``. This treats the z of one
       family as independent (the registry keeps standard errors only, not the fit's covariance).
       In the ``triad_lm`` fit of the 18-position schedule the correlations within a family are
       small (at most about 0.2: biases 0.13, scale factors 0.14, angles and nonlinearity below
       0.1), while across families of one axis they reach 0.95 (``b_x`` with ``S_nl_x``, 0.83
       with ``dS_x``): grouping by family, not by axis, keeps the approximation good, and the
       combination step below needs no independence. ``benchmarks/thermal_sim.py`` measures the
       resulting rate through the real stages. The chi-square test pools a jump spread over
       the family: a jump of ``d`` sigma on the three biases gives noncentrality ``3 d^2`` (27 for
       3 sigma), where a per-coefficient test would have to catch each bias on its own.
    3. The families tested for a unit (every check kind, sensor and method; their number ``F`` is
       ``n_families``) are combined with Holm's step-down procedure: sorted p-values
       ``p_(1) <= p_(2) <= ...``, family ``j`` is rejected while ``p_(j) <= alpha / (F - j + 1)``.
       The unit drifted (``unit_drift``) when its smallest ``p <= alpha / F``: this is the
       Bonferroni rule, so the probability that a unit which has not drifted is flagged is at most
       ``alpha`` whatever the dependence between families (the history and thermal checks of one
       coefficient share its latest value and, at the latest temperature, earlier sessions too),
       as long as each family's p-value is valid, i.e. its z are standard normal for a unit that
       did not drift: for the history check that needs stated errors that are honest, for the
       thermal check also an earlier-session model of the right order (it is out of sample, so
       the latest value is independent of it); Holm names more of the rejected families than plain
       Bonferroni with the same guarantee. ``family_p_holm`` is the Holm-adjusted p-value (compare
       it with ``alpha``), ``unit_p = min(1, F * min p)`` the unit's adjusted p-value.

    Power, at ``alpha = 0.01`` and ``F = 4`` (accelerometer triad, history check only): a 3-sigma
    jump on all three biases is flagged with probability 0.95 (0.93 at ``F = 8``, accelerometer and
    gyro; 0.90 at ``F = 14``), a 5-sigma jump on all three with probability 1.00. A 3-sigma jump
    on ONE bias gives noncentrality 9 only and is flagged with probability 0.31 (``F = 4``) to
    0.19 (``F = 16``); 5 sigma on one bias: 0.93 to 0.86. Single-coefficient jumps of 3 sigma are
    not reliably caught by any rule that holds a 1 % per-unit false-alarm rate over dozens of
    coefficients.

    Both checks (``benchmarks/thermal_sim.py``, 1000 simulated units calibrated at 5, 25 and
    45 C twice, then at 25 C; ``F = 8``): 0.6 % of quiet units flagged (Wilson 95 % interval
    0.3..1.3 %), quiet thermal z with sd 1.04 and median ``|z|`` 0.62; a 3-sigma jump (the
    thermal check's sigma) on the three biases is flagged in 93.5 % of units (thermal families
    alone 92.6 %), 5 sigma in 100 %. The thermal z is standard normal only as far as the earlier
    sessions resolve the temperature curve: with a quadratic term of about one se over 20 C
    (``benchmarks/thermal.py``) 1.45 % of quiet thermal z exceed 2.576 (1 % nominal), while the
    per-unit rate stays at 0.9 %.

    Row flags follow the unit decision: a ``history``/``thermal`` row is ``flagged`` when its
    family is rejected and it is among the family's contributors (``|z| >= 1.96``, or the largest
    ``|z|`` of the family), and its ``reason`` names the family, its chi-square, p-value and the
    Holm-adjusted p-value. :func:`flagged_units` and :func:`unit_verdicts` give the verdicts.

Separate checks, with their own rates
    - ``limit``: ``|value|`` beyond an absolute limit per parameter (``abs_limits``); a
      specification check, no statistical rate (a unit inside its limits is never flagged).
    - ``fleet``: per fleet, each parameter's latest values get robust z-scores
      ``0.6745 (x - median) / MAD``; beyond ``robust_k`` (3.5) is an outlier. For normally
      distributed values that is about 0.05 % per parameter and unit, so with 24 parameters about
      1 % of ordinary units show at least one fleet outlier; it says the unit is unusual among its
      peers, not that it drifted.

    Neither enters ``unit_drift``; pass ``checks`` to :func:`flagged_units` to include them.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import polars as pl

from strapcal.errors import FitError, InputError
from strapcal.thermal import ThermalModel, fit_polynomial

__all__ = [
    "AUDIT",
    "REGISTRY",
    "UNIT_VERDICT",
    "AuditParams",
    "audit_fleet",
    "build_registry",
    "flagged_units",
    "parameter_family",
    "query_registry",
    "unit_verdicts",
]

REGISTRY: dict[str, pl.DataType] = {
    "unit": pl.String(),
    "session": pl.String(),
    "date": pl.String(),
    "temp_c": pl.Float64(),
    "sensor": pl.String(),
    "method": pl.String(),
    "parameter": pl.String(),
    "value": pl.Float64(),
    "se": pl.Float64(),
    "uom": pl.String(),
    "source_hash": pl.String(),
    "source": pl.String(),
}

AUDIT: dict[str, pl.DataType] = {
    "unit": pl.String(),
    "session": pl.String(),
    "sensor": pl.String(),
    "method": pl.String(),
    "parameter": pl.String(),
    "check": pl.String(),  # "history" | "thermal" | "limit" | "fleet"
    "value": pl.Float64(),
    "reference": pl.Float64(),
    "z": pl.Float64(),
    "flagged": pl.Boolean(),
    "reason": pl.String(),
    # the family test of the row (history/thermal rows with a stated se; else null)
    "family": pl.String(),  # "bias" | "scale" | "misalignment" | "nonlinearity" | parameter
    "family_dof": pl.Int32(),
    "family_chi2": pl.Float64(),
    "family_p": pl.Float64(),
    "family_p_holm": pl.Float64(),
    # the unit's decision, repeated on every row of the unit
    "n_families": pl.Int32(),
    "unit_p": pl.Float64(),
    "alpha": pl.Float64(),
    "unit_drift": pl.Boolean(),
}

#: One row per unit: the per-unit drift decision and the separate checks (:func:`unit_verdicts`).
UNIT_VERDICT: dict[str, pl.DataType] = {
    "unit": pl.String(),
    "drift": pl.Boolean(),
    "unit_p": pl.Float64(),
    "alpha": pl.Float64(),
    "n_families": pl.Int32(),
    "families": pl.String(),  # the rejected families, "; "-separated
    "limit_flags": pl.Int32(),
    "fleet_flags": pl.Int32(),
    "reason": pl.String(),
}


def build_registry(
    coefficients: Mapping[str, pl.DataFrame], sessions: pl.DataFrame
) -> pl.DataFrame:
    """Stack coefficient tables (by source name) with session date, temperature and hash.

    Parameters
    ----------
    coefficients
        Source name (e.g. ``"fit.acc_triad"``) to a COEFFICIENTS frame.
    sessions
        SESSIONS frame(s) of the units (date, source_hash).

    Raises
    ------
    InputError
        When two rows describe the same (unit, session, sensor, method, parameter).
    """
    parts = []
    for source, frame in sorted(coefficients.items()):
        if frame.height == 0:
            continue
        parts.append(
            frame.select(
                "unit", "session", "sensor", "method", "parameter", "value", "se", "uom", "temp_c"
            ).with_columns(pl.lit(source).alias("source"))
        )
    if not parts:
        return pl.DataFrame(schema=REGISTRY)
    rows = pl.concat(parts)
    dup = (
        rows.group_by("unit", "session", "sensor", "method", "parameter")
        .agg(pl.col("source").sort().alias("sources"), pl.len().alias("n"))
        .filter(pl.col("n") > 1)
        .sort("unit", "session", "sensor", "method", "parameter")
    )
    if dup.height:
        d = dup.row(0, named=True)
        raise InputError(
            f"registry: unit {d['unit']!r} session {d['session']!r} {d['sensor']} {d['method']} "
            f"{d['parameter']} appears {d['n']} times, from {' and '.join(d['sources'])}; "
            "each calibration may come from one source only"
        )
    meta = sessions.select("unit", "session", "date", "source_hash").unique(["unit", "session"])
    out = rows.join(meta, on=["unit", "session"], how="left")
    return (
        out.select(list(REGISTRY))
        .cast(pl.Schema(REGISTRY))
        .sort("unit", "date", "session", "sensor", "method", "parameter")
    )


def query_registry(
    registry: pl.DataFrame,
    *,
    unit: str | None = None,
    parameter: str | None = None,
    since: str | None = None,
    method: str | None = None,
) -> pl.DataFrame:
    """Rows of ``registry`` matching every given filter (``since``: ISO date, inclusive)."""
    expr = pl.lit(True)
    if unit is not None:
        expr &= pl.col("unit") == unit
    if parameter is not None:
        expr &= pl.col("parameter") == parameter
    if method is not None:
        expr &= pl.col("method") == method
    if since is not None:
        expr &= pl.col("date") >= since
    return registry.filter(expr)


_FAMILIES: tuple[tuple[str, re.Pattern[str]], ...] = (
    ("bias", re.compile(r"b_[xyz]|b_raw_[xyz]")),
    ("scale", re.compile(r"dS_[xyz]|S_f_[xyz]")),
    ("misalignment", re.compile(r"theta_(yz|xy|zx)|phi_(xz|yz|zy|xy|yx|zx)")),
    ("nonlinearity", re.compile(r"S_nl_[xyz]")),
)
_FAMILY_LABEL = {
    "bias": "biases",
    "scale": "scale factors",
    "misalignment": "misalignment angles",
    "nonlinearity": "nonlinearity",
}
#: A row of a rejected family is flagged when ``|z|`` reaches this (or is the family's largest).
CONTRIBUTOR_Z = 1.96


def parameter_family(parameter: str) -> str:
    """The family of a coefficient name (see the module docstring); else the name itself."""
    for name, pattern in _FAMILIES:
        if pattern.fullmatch(parameter):
            return name
    return parameter


@dataclass(frozen=True)
class AuditParams:
    """Thresholds of the drift audit.

    ``alpha``: the per-unit family-wise false-alarm probability of the history and thermal checks
    (default 0.01: at most 1 % of units that have not drifted are flagged; see the module
    docstring); ``robust_k``: robust z threshold of the fleet check; ``abs_limits``: parameter
    name to the largest allowed ``|value|``; ``methods``: which coefficient methods to audit;
    ``history_temp_tol_c``: earlier sessions count as history only when calibrated within this
    many degrees of the latest one (temperatures closer than this are one temperature, also for
    the thermal check); ``thermal_max_order``: the highest polynomial order of the thermal
    check's model of the earlier sessions (keep it equal to the ``thermal.fit`` stage's
    ``max_order``).
    """

    alpha: float = 0.01
    robust_k: float = 3.5
    abs_limits: Mapping[str, float] = field(default_factory=dict)
    methods: tuple[str, ...] = ("triad_lm", "axis_linear")
    history_temp_tol_c: float = 2.0
    thermal_max_order: int = 3

    def __post_init__(self) -> None:
        alpha = self.alpha
        if isinstance(alpha, bool) or not isinstance(alpha, int | float) or not 0 < alpha < 1:
            raise ValueError(
                f"alpha = {alpha!r}: must be a probability strictly between 0 and 1 "
                "(e.g. 0.01 for at most 1 % of quiet units flagged)"
            )
        if not self.robust_k > 0:
            raise ValueError(f"robust_k = {self.robust_k!r}: must be positive (e.g. 3.5)")
        if not self.history_temp_tol_c >= 0:
            raise ValueError(
                f"history_temp_tol_c = {self.history_temp_tol_c!r}: must be non-negative"
            )
        order = self.thermal_max_order
        if isinstance(order, bool) or not isinstance(order, int) or not 0 <= order <= 5:
            raise ValueError(
                f"thermal_max_order = {order!r}: must be an integer from 0 to 5 "
                "(the thermal.fit stage's max_order, default 3)"
            )


def _row(
    latest: Mapping[str, object],
    check: str,
    reference: float | None,
    z: float | None,
    flagged: bool,
    reason: str,
    *,
    tested: bool = False,
) -> dict[str, object]:
    return {
        "unit": latest["unit"],
        "session": latest["session"],
        "sensor": latest["sensor"],
        "method": latest["method"],
        "parameter": latest["parameter"],
        "check": check,
        "value": latest["value"],
        "reference": reference,
        "z": z,
        "flagged": flagged,
        "reason": reason,
        "_tested": tested,
    }


def _holm(pvalues: Sequence[float]) -> list[float]:
    """Holm-adjusted p-values (same order as ``pvalues``)."""
    n = len(pvalues)
    order = sorted(range(n), key=lambda i: pvalues[i])
    adj = [1.0] * n
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (n - rank) * pvalues[i]))
        adj[i] = running
    return adj


def _decide(rows: list[dict[str, object]], alpha: float) -> None:
    """Family tests, Holm over each unit's families, row flags and reasons (in place)."""
    from scipy.stats import chi2

    by_unit: dict[object, list[dict[str, object]]] = {}
    for r in rows:
        by_unit.setdefault(r["unit"], []).append(r)
    for unit_rows in by_unit.values():
        fams: dict[tuple[str, str, str, str], list[dict[str, object]]] = {}
        for r in unit_rows:
            r.update(family=None, family_dof=None, family_chi2=None, family_p=None)
            r["family_p_holm"] = None
            if r.pop("_tested"):
                fam = parameter_family(str(r["parameter"]))
                key = (str(r["check"]), str(r["sensor"]), str(r["method"]), fam)
                fams.setdefault(key, []).append(r)
        keys = sorted(fams)
        stats = []
        for key in keys:
            zs = [float(r["z"]) for r in fams[key]]  # type: ignore[arg-type]
            x = float(sum(z * z for z in zs))
            stats.append((x, len(zs), float(chi2.sf(x, len(zs)))))
        adj = _holm([s[2] for s in stats])
        n_fam = len(keys)
        unit_p = min(1.0, n_fam * min(s[2] for s in stats)) if stats else None
        for r in unit_rows:
            r.update(n_families=n_fam, unit_p=unit_p, alpha=alpha)
            r["unit_drift"] = unit_p is not None and unit_p <= alpha
        for key, (x, dof, pv), p_adj in zip(keys, stats, adj, strict=True):
            members = fams[key]
            rejected = p_adj <= alpha
            z_max = max(abs(float(r["z"])) for r in members)  # type: ignore[arg-type]
            label = _FAMILY_LABEL.get(key[3], key[3])
            summary = (
                f"{key[1]} {key[2]} {label} ({key[0]}): chi2 {x:.1f} on {dof} dof, "
                f"p {pv:.2g}, Holm-adjusted {p_adj:.2g} over {n_fam} families"
            )
            for r in members:
                z = abs(float(r["z"]))  # type: ignore[arg-type]
                r.update(family=key[3], family_dof=dof, family_chi2=x, family_p=pv)
                r["family_p_holm"] = p_adj
                note = str(r["reason"])
                if not rejected:
                    r["flagged"], r["reason"] = False, note
                elif z >= CONTRIBUTOR_Z or z == z_max:
                    r["flagged"] = True
                    r["reason"] = f"{summary} <= alpha {alpha:g}; {r['parameter']} {note}"
                else:
                    r["flagged"] = False
                    r["reason"] = (
                        f"{summary} <= alpha {alpha:g}; {r['parameter']} moved less than "
                        f"{CONTRIBUTOR_Z:g} sigma ({note})"
                    )


def _n_temperatures(temps: Sequence[float], tol: float) -> int:
    """Number of distinct temperatures: sorted values more than ``tol`` apart start a new one."""
    t = sorted(temps)
    return (1 + sum(b - a > tol for a, b in zip(t, t[1:], strict=False))) if t else 0


def _thermal_check(
    r: Mapping[str, object],
    *,
    at: float | None,
    tol: float,
    max_order: int,
) -> tuple[float | None, float | None, str | None]:
    """``(prediction, se, what)`` of the earlier sessions' model at ``at`` (``what`` describes
    the model for the reason), or ``(None, None, reason)`` when the check cannot be made (see
    the module docstring)."""
    temps = [float(t) for t in r["e_t"]]  # type: ignore[attr-defined]
    m = len(temps)
    n_t = _n_temperatures(temps, tol)
    if n_t < 2:
        where = f" ({temps[0]:.1f} C)" if temps else ""
        return (
            None,
            None,
            f"not tested: the unit's {m} earlier session(s) are at one temperature{where}; "
            "a temperature model needs earlier calibrations at two or more temperatures",
        )
    if m < 3:
        return (
            None,
            None,
            f"not tested: the unit's {m} earlier sessions leave no degree of freedom for a "
            "temperature slope; a temperature model needs 3 or more earlier calibrations at two "
            "or more temperatures",
        )
    if at is None:
        return None, None, "not tested: the latest calibration states no temperature"
    lo, hi = min(temps), max(temps)
    if not lo - tol <= at <= hi + tol:
        return (
            None,
            None,
            f"not tested: {at:.1f} C is outside the temperatures of the unit's {m} earlier "
            f"sessions, {lo:.1f}..{hi:.1f} C (by more than {tol:g} C); the audit does not "
            "extrapolate a temperature model",
        )
    se_list = [np.nan if v is None else float(v) for v in r["e_se"]]  # type: ignore[attr-defined]
    try:
        fit = fit_polynomial(
            np.asarray(temps),
            np.asarray(r["e_v"], dtype=np.float64),
            se=np.asarray(se_list, dtype=np.float64),
            t_ref=25.0,
            max_order=max_order,
        )
    except FitError as exc:
        return None, None, f"not tested: {exc}"
    pred = float(fit.evaluate(at))
    pred_se = float(fit.evaluate_se(at)[0])
    if not (math.isfinite(pred) and math.isfinite(pred_se)):
        return (
            None,
            None,
            f"not tested: the temperature model of the unit's {m} earlier sessions has no "
            "finite standard error (their calibrations state none and leave no scatter)",
        )
    outside = max(lo - at, at - hi, 0.0)
    note = (
        f"the temperature model (order {fit.order}) of the unit's {m} earlier sessions at "
        f"{n_t} temperatures, {lo:.1f}..{hi:.1f} C, at {at:.1f} C"
    )
    if outside >= 0.05:  # below the 0.1 C shown: inside
        note += f" ({outside:.1f} C beyond their range, extrapolated)"
    return pred, pred_se, note


def audit_fleet(
    registry: pl.DataFrame,
    *,
    params: AuditParams | None = None,
    thermal: Mapping[str, ThermalModel] | None = None,
    temp_c: float | None = None,
) -> pl.DataFrame:
    """Audit every unit's latest calibration (see module docstring); rows in :data:`AUDIT`.

    ``temp_c``: the temperature at which each unit's own temperature model is evaluated (e.g.
    today's operating temperature); by default the temperature of the latest calibration. The
    thermal check compares the latest calibration's value with the prediction, at that
    temperature, of a model fitted to the unit's earlier sessions only.

    ``thermal``: the stored temperature models (``thermal.fit``, fitted on all sessions); not
    used for the drift decision (they contain the latest calibration), only quoted in the
    reason of a thermal row when ``temp_c`` is given.
    """
    p = params or AuditParams()
    reg = registry.filter(pl.col("method").is_in(list(p.methods)) & pl.col("value").is_not_null())
    if reg.height == 0:
        return pl.DataFrame(schema=AUDIT)
    by = ["unit", "sensor", "method", "parameter"]
    ranked = reg.sort(*by, "date", "session").with_columns(
        (pl.int_range(pl.len()).over(by) == pl.len().over(by) - 1).alias("_latest")
    )
    latest = ranked.filter(pl.col("_latest")).drop("_latest")
    history = (
        ranked.filter(~pl.col("_latest"))
        .drop("_latest")
        .join(latest.select(*by, pl.col("temp_c").alias("_t_latest")), on=by, how="left")
        .filter(
            (pl.col("temp_c").is_null() & pl.col("_t_latest").is_null())
            | ((pl.col("temp_c") - pl.col("_t_latest")).abs() <= p.history_temp_tol_c)
        )
    )
    hist_stats = history.group_by("unit", "sensor", "method", "parameter").agg(
        pl.col("value").mean().alias("h_mean"),
        pl.col("value").std().alias("h_std"),
        pl.col("se").mean().alias("h_se"),
        pl.len().alias("h_n"),
    )
    latest = latest.join(hist_stats, on=["unit", "sensor", "method", "parameter"], how="left")
    earlier = (
        ranked.filter(~pl.col("_latest") & pl.col("temp_c").is_not_null())
        .group_by(by)
        .agg(
            pl.col("temp_c").alias("e_t"), pl.col("value").alias("e_v"), pl.col("se").alias("e_se")
        )
    )
    latest = latest.join(earlier, on=by, how="left")
    out: list[dict[str, object]] = []
    for r in latest.sort("unit", "sensor", "method", "parameter").iter_rows(named=True):
        value = float(r["value"])
        stated = r["se"] is not None and math.isfinite(r["se"]) and r["se"] > 0
        se = float(r["se"]) if stated else 0.0
        untested = "" if stated else "not tested: the calibration states no standard error"
        if r["h_n"]:
            m = int(r["h_n"])
            spread = max(
                float(r["h_std"]) if r["h_std"] is not None else 0.0,
                float(r["h_se"]) if r["h_se"] is not None else 0.0,
            )
            denom = math.sqrt(se**2 + spread**2 / m)
            z = (
                (value - float(r["h_mean"])) / denom
                if denom > 0
                else math.inf * np.sign(value - r["h_mean"])
            )
            note = f"{z:+.1f} sigma from the unit's {m} earlier session(s)"
            tested = stated and math.isfinite(z)
            out.append(
                _row(
                    r,
                    "history",
                    float(r["h_mean"]),
                    float(z),
                    False,
                    note if tested else untested,
                    tested=tested,
                )
            )
        at = temp_c if temp_c is not None else r["temp_c"]
        at = None if at is None else float(at)
        e_t = r["e_t"] or []
        own = [] if r["temp_c"] is None else [float(r["temp_c"])]
        if _n_temperatures([*map(float, e_t), *own], p.history_temp_tol_c) >= 2:
            r = {**r, "e_t": e_t, "e_v": r["e_v"] or [], "e_se": r["e_se"] or []}
            ref, ref_se, t_note = _thermal_check(
                r, at=at, tol=p.history_temp_tol_c, max_order=p.thermal_max_order
            )
            z_t: float | None = None
            tested = False
            if ref is None or ref_se is None:
                reason = str(t_note)
            else:
                denom = math.sqrt(se**2 + ref_se**2)
                z_t = (value - ref) / denom if denom > 0 else math.nan
                tested = stated and math.isfinite(z_t)
                reason = f"{z_t:+.1f} sigma from {t_note}" if tested else untested
            model = (thermal or {}).get(str(r["unit"]))
            key = (str(r["sensor"]), str(r["method"]), str(r["parameter"]), "all")
            if temp_c is not None and model is not None and key in model.fits:
                v_all, _se_all, inside = model.evaluate(
                    sensor=key[0], method=key[1], parameter=key[2], temp_c=float(temp_c)
                )
                reason += (
                    f"; the stored model of all sessions (in-sample, not tested) gives "
                    f"{v_all:.6g} at {float(temp_c):.1f} C" + ("" if inside else " (extrapolated)")
                )
            out.append(_row(r, "thermal", ref, z_t, False, reason, tested=tested))
        limit = p.abs_limits.get(str(r["parameter"]))
        if limit is not None:
            flagged = abs(value) > limit
            reason = (
                f"|{r['parameter']}| = {abs(value):.4g} exceeds the limit {limit:.4g}"
                if flagged
                else ""
            )
            out.append(_row(r, "limit", limit, None, bool(flagged), reason))
    fleet = latest.group_by("sensor", "method", "parameter").agg(
        pl.col("value").median().alias("f_med"),
        (pl.col("value") - pl.col("value").median()).abs().median().alias("f_mad"),
        pl.col("unit").n_unique().alias("f_n"),
    )
    latest = latest.join(fleet, on=["sensor", "method", "parameter"], how="left")
    for r in latest.sort("unit", "sensor", "method", "parameter").iter_rows(named=True):
        if r["f_n"] < 5 or not r["f_mad"]:
            continue
        z = 0.6745 * (float(r["value"]) - float(r["f_med"])) / float(r["f_mad"])
        flagged = abs(z) > p.robust_k
        reason = f"robust z {z:+.1f} against the fleet's {r['f_n']} units" if flagged else ""
        out.append(_row(r, "fleet", float(r["f_med"]), z, bool(flagged), reason))
    if not out:
        return pl.DataFrame(schema=AUDIT)
    _decide(out, p.alpha)
    return pl.DataFrame(out, schema=AUDIT)


def flagged_units(
    audit: pl.DataFrame, *, checks: Sequence[str] = ("history", "thermal")
) -> list[str]:
    """Units rejected by the per-unit drift rule (sorted).

    With the default ``checks`` these are the units whose ``unit_drift`` is true: every rejected
    family flags at least one of its rows, and only rows of rejected families are flagged.
    Adding ``"limit"`` and/or ``"fleet"`` also returns units with a flagged row of those separate
    checks.
    """
    expr = pl.col("flagged") & pl.col("check").is_in(list(checks))
    return sorted(audit.filter(expr)["unit"].unique().to_list())


def unit_verdicts(audit: pl.DataFrame) -> pl.DataFrame:
    """One :data:`UNIT_VERDICT` row per unit of an :data:`AUDIT` table (sorted by unit)."""
    if audit.height == 0 or "unit_drift" not in audit.columns:
        return pl.DataFrame(schema=UNIT_VERDICT)
    rows = []
    for (unit,), grp in audit.sort("unit").group_by("unit", maintain_order=True):
        first = grp.row(0, named=True)
        fams = (
            grp.filter(
                pl.col("family").is_not_null() & (pl.col("family_p_holm") <= pl.col("alpha"))
            )
            .group_by("check", "sensor", "method", "family")
            .agg(pl.col("family_p").first(), pl.col("family_p_holm").first())
            .sort("family_p", "check", "sensor", "method", "family")
        )
        names = [
            f"{f['sensor']} {f['method']} {_FAMILY_LABEL.get(f['family'], f['family'])} "
            f"({f['check']}, p {f['family_p']:.2g})"
            for f in fams.iter_rows(named=True)
        ]
        n_limit = int(grp.filter((pl.col("check") == "limit") & pl.col("flagged")).height)
        n_fleet = int(grp.filter((pl.col("check") == "fleet") & pl.col("flagged")).height)
        drift = bool(first["unit_drift"])
        n_fam = int(first["n_families"] or 0)
        alpha = first["alpha"]
        if n_fam == 0:
            reason = (
                "not tested: no earlier session at the latest calibration's temperature and no "
                "temperature model of earlier sessions that covers it"
            )
        elif drift:
            reason = (
                f"drifted: unit p {first['unit_p']:.2g} <= alpha {alpha:g} "
                f"(Bonferroni over {n_fam} families); rejected: {'; '.join(names)}"
            )
        else:
            reason = (
                f"no drift: unit p {first['unit_p']:.2g} > alpha {alpha:g} "
                f"(Bonferroni over {n_fam} families)"
            )
        rows.append(
            {
                "unit": unit,
                "drift": drift,
                "unit_p": first["unit_p"],
                "alpha": alpha,
                "n_families": n_fam,
                "families": "; ".join(names),
                "limit_flags": n_limit,
                "fleet_flags": n_fleet,
                "reason": reason,
            }
        )
    return pl.DataFrame(rows, schema=UNIT_VERDICT)
