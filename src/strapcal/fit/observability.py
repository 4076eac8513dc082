"""Which triad parameters a recording determines: rank, conditioning and null space of the Jacobian.

Method
------
The whitened Jacobian ``J_w = W^(1/2) J`` (rows divided by each residual's standard error) is
*equilibrated*: every column is divided by its Euclidean norm, so the analysis does not depend on
the parameters' units. Its singular values ``s_1 >= ... >= s_k`` give

* the numerical rank: the number of ``s_i > RTOL * s_1`` with :data:`RTOL` ``= 1e-6``
  (and ``s_i > 0``); an all-zero column (a parameter the residual does not depend on) is rank
  deficient by construction;
* the condition number ``s_1 / s_rank`` of the observable part;
* the null space: right singular vectors of the singular values below the threshold.

A parameter is *unobservable* when the squared norm of its row in the (equilibrated) null-space
basis exceeds :data:`WEIGHT_TOL` ``= 1e-3``, i.e. a direction the data cannot see moves it. A
null-space direction that moves two parameters is a *confounding*: the data determine only the
combination orthogonal to it, reported as e.g. ``"b_z + 96.17*S_nl_z"``.

Structural observability is a property of the geometry, so the fits evaluate it on the *idealised*
Jacobian: the ideal sensor (all parameters nominal) seeing the reference vectors (commanded rates,
or gravity directions with misalignment-sized components snapped to zero). That makes symmetries
exact (a common rotation of the gyro triad leaves every rate norm unchanged) instead of hidden
behind second-order terms of a few milliradians. Conditioning and standard errors are then computed
at the solution.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "RTOL",
    "WEIGHT_TOL",
    "Observability",
    "analyse_jacobian",
    "choose_fixed",
]

Array = NDArray[np.float64]

#: Relative singular-value threshold below which a direction counts as unobservable.
RTOL = 1e-6
#: Null-space weight above which a parameter counts as moved by an unobservable direction.
WEIGHT_TOL = 1e-3


@dataclass(frozen=True)
class Observability:
    """Result of :func:`analyse_jacobian`.

    Attributes
    ----------
    names
        Parameter names of the analysed columns.
    rank
        Numerical rank of the equilibrated whitened Jacobian.
    condition_number
        ``s_1 / s_rank`` (inf when the rank is 0).
    singular_values
        All singular values, descending (equilibrated columns).
    null_space
        Basis of the null space in physical parameter units, shape (k, n_null).
    unobservable
        Names of parameters moved by a null-space direction.
    notes
        One line per null-space direction naming the parameters with significant weight and, for
        two-parameter confoundings, the combination the data do determine.
    """

    names: tuple[str, ...]
    rank: int
    condition_number: float
    singular_values: Array
    null_space: Array
    unobservable: tuple[str, ...]
    notes: tuple[str, ...]
    #: two-parameter confoundings ``(a, b, c)``: the data determine only ``p_a + c p_b``
    confoundings: tuple[tuple[str, str, float], ...] = ()


def _equilibrate(jac: Array) -> tuple[Array, Array]:
    norms = np.linalg.norm(jac, axis=0)
    scale = np.where(norms > 0, norms, 1.0)
    return jac / scale, scale


def _rank(s: Array, rtol: float) -> int:
    if s.size == 0 or s[0] <= 0:
        return 0
    return int(np.sum(s > rtol * s[0]))


def analyse_jacobian(
    jac: Array, *, names: Sequence[str], rtol: float = RTOL, weight_tol: float = WEIGHT_TOL
) -> Observability:
    """Rank, conditioning and null space of a whitened Jacobian ``(m, k)``.

    Parameters
    ----------
    jac
        Whitened Jacobian, one column per parameter in ``names``.
    names
        Parameter names.
    rtol, weight_tol
        Thresholds (see the module docstring).

    Examples
    --------
    >>> import numpy as np
    >>> obs = analyse_jacobian(np.array([[1.0, 2.0], [1.0, 2.0]]), names=("b", "c"))
    >>> obs.rank, obs.unobservable
    (1, ('b', 'c'))
    """
    j = np.asarray(jac, dtype=np.float64)
    k = j.shape[1]
    zero_cols = np.linalg.norm(j, axis=0) == 0
    je, scale = _equilibrate(j)
    je[:, zero_cols] = 0.0
    if j.shape[0] == 0:
        s = np.zeros(0)
        vt = np.eye(k)
    else:
        _, s, vt = np.linalg.svd(je, full_matrices=True)
    rank = _rank(s, rtol)
    s_full = np.zeros(k)
    s_full[: s.size] = s[:k]
    null_eq = vt[rank:].T  # (k, n_null), equilibrated coordinates
    weights = np.sum(null_eq**2, axis=1)
    unobs = tuple(n for n, w in zip(names, weights, strict=True) if w > weight_tol)
    null_phys = null_eq / scale[:, None]
    notes: list[str] = []
    conf: list[tuple[str, str, float]] = []
    # describe the null space in a readable basis: reduced row echelon form of the null basis
    if null_eq.shape[1]:
        basis = _readable_basis(null_eq, weight_tol)
        for vec in basis.T:
            idx = [i for i in range(k) if vec[i] ** 2 > weight_tol * float(np.sum(vec**2))]
            if len(idx) == 1:
                notes.append(f"{names[idx[0]]} is not determined by this recording")
            elif len(idx) == 2:
                a, b = idx
                # J_b = c J_a with c = -n_a / n_b (physical units): data see p_a + c p_b
                na, nb = vec[a] / scale[a], vec[b] / scale[b]
                c = float(-na / nb)
                conf.append((names[a], names[b], c))
                notes.append(
                    f"{names[a]} and {names[b]} are confounded: only the combination "
                    f"{names[a]} + {c:.6g}*{names[b]} is determined"
                )
            else:
                notes.append(
                    "a combination of " + ", ".join(names[i] for i in idx) + " is not determined"
                )
    cond = float(s_full[0] / s_full[rank - 1]) if rank > 0 else float("inf")
    return Observability(
        names=tuple(names),
        rank=rank,
        condition_number=cond,
        singular_values=s_full,
        null_space=null_phys,
        unobservable=unobs,
        notes=tuple(notes),
        confoundings=tuple(conf),
    )


def _readable_basis(null_eq: Array, tol: float) -> Array:
    """Null-space basis in reduced row echelon form (sparse, one pivot parameter per vector)."""
    a = null_eq.T.copy()  # (n_null, k)
    rows, cols = a.shape
    r = 0
    for c in range(cols):
        if r >= rows:
            break
        piv = r + int(np.argmax(np.abs(a[r:, c])))
        if abs(a[piv, c]) < np.sqrt(tol):
            continue
        a[[r, piv]] = a[[piv, r]]
        a[r] /= a[r, c]
        for i in range(rows):
            if i != r:
                a[i] -= a[i, c] * a[r]
        r += 1
    a[np.abs(a) < 1e-12] = 0.0
    return a.T


def choose_fixed(
    jac: Array,
    *,
    names: Sequence[str],
    priority: Sequence[str],
    rtol: float = RTOL,
    weight_tol: float = WEIGHT_TOL,
) -> tuple[str, ...]:
    """A minimal set of parameters to hold at nominal so that the rest are fully determined.

    Candidates are the unobservable parameters, tried in ``priority`` order (e.g. angles, then
    nonlinearity, then scale, then bias); a candidate is fixed when removing its column does not
    lower the rank, until the remaining columns have full rank.
    """
    j = np.asarray(jac, dtype=np.float64)
    obs = analyse_jacobian(j, names=names, rtol=rtol, weight_tol=weight_tol)
    free = list(range(len(names)))
    fixed: list[str] = []
    target = obs.rank
    order = [names.index(p) for p in priority if p in names and p in obs.unobservable]
    order += [i for i, n in enumerate(names) if n in obs.unobservable and i not in order]
    for i in order:
        if len(free) == target:
            break
        trial = [f for f in free if f != i]
        je, _ = _equilibrate(j[:, trial])
        s = np.asarray(
            np.linalg.svd(je, compute_uv=False) if je.size else np.zeros(0), dtype=np.float64
        )
        if _rank(s, rtol) == target:
            free = trial
            fixed.append(names[i])
    return tuple(fixed)
