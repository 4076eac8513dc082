"""Alignment of detected segments to a protocol's steps (dynamic programming).

The detected segments and the protocol steps are two ordered sequences. A segment may match a
step when their kinds agree and the measured quantity is within tolerance of the commanded one;
the alignment maximises, in this order of priority,

1. the number of matched pairs (each pair scores :data:`MATCH_WEIGHT`),
2. the agreement of the matched pairs (``1 - (err / tol)^2`` in ``[0, 1]``),
3. the duration of the matched segments (a bonus below 0.1, so longer stills win ties),

keeping both orders (a monotone alignment), so extra segments and missing steps are tolerated.
The score matrix is computed by the caller; this module only aligns.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["MATCH_WEIGHT", "align"]

#: Score of any admissible pair, larger than the sum of all quality and duration terms of a pair.
MATCH_WEIGHT = 10.0


def align(score: NDArray[np.float64]) -> list[tuple[int, int]]:
    """Monotone alignment maximising the summed pair score.

    Parameters
    ----------
    score
        ``(n_segments, n_steps)``; ``-inf`` (or any non-finite value) marks a pair that may not
        match, finite values are the pair's score (``> 0``).

    Returns
    -------
    list of (segment index, step index)
        Matched pairs in increasing order of both indices.

    Examples
    --------
    >>> s = np.array([[11.0, -np.inf], [10.5, 10.2], [-np.inf, 11.0]])
    >>> align(s)
    [(0, 0), (2, 1)]
    """
    s = np.asarray(score, dtype=np.float64)
    n, m = s.shape
    f = np.zeros((n + 1, m + 1))
    ok = np.isfinite(s)
    sl = np.where(ok, s, 0.0).tolist()
    okl = ok.tolist()
    fl = f.tolist()
    for i in range(1, n + 1):
        prev = fl[i - 1]
        cur = fl[i]
        si = sl[i - 1]
        oki = okl[i - 1]
        for k in range(1, m + 1):
            best = prev[k] if prev[k] >= cur[k - 1] else cur[k - 1]
            if oki[k - 1]:
                diag = prev[k - 1] + si[k - 1]
                if diag > best:
                    best = diag
            cur[k] = best
    pairs: list[tuple[int, int]] = []
    i, k = n, m
    while i > 0 and k > 0:
        here = fl[i][k]
        if okl[i - 1][k - 1] and here == fl[i - 1][k - 1] + sl[i - 1][k - 1]:
            pairs.append((i - 1, k - 1))
            i -= 1
            k -= 1
        elif here == fl[i - 1][k]:
            i -= 1
        else:
            k -= 1
    pairs.reverse()
    return pairs
