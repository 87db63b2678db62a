"""Paired comparisons of blocks of runs: run r of one block against run r of another.

On the run axis, two trainings with the same ``seed``, ``runs`` and networks start run r from the same
weights (one generator draws every run's), so a change to the exploration or the learner can be read run
by run: the differences of the pairs carry less of the seeds' spread than the two means do. The test is
Student's paired t (two-sided), with its p computed exactly for the integer degrees of freedom of R - 1
pairs (Abramowitz & Stegun 26.7.3 and 26.7.4; to about 1e-15 absolute, so p below that reads 0), so no
statistics package is needed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence


def two_sided_t_p(t: float, df: int) -> float:
    """``P(|T| >= |t|)`` for Student's t with ``df`` (a positive integer) degrees of freedom.

    With ``theta = atan(|t| / sqrt(df))``, ``A = P(|T| < |t|)`` is a finite sum in ``cos(theta)``:
    for odd ``df``, ``(2 / pi) (theta + sin cos (1 + 2/3 cos^2 + (2 4)/(3 5) cos^4 + ...))`` up to
    ``cos^(df-3)``; for even ``df``, ``sin (1 + 1/2 cos^2 + (1 3)/(2 4) cos^4 + ...)`` up to ``cos^(df-2)``.

    >>> round(two_sided_t_p(1.0, 1), 6), round(two_sided_t_p(2.0, 2), 6)   # 1 - 2 atan(1)/pi, 1 - 2/sqrt(6)
    (0.5, 0.183503)

    Raises:
        ValueError: naming the argument, for ``df`` not a positive integer or ``t`` not a number.
    """
    if isinstance(df, bool) or not isinstance(df, int) or df < 1:
        raise ValueError(f"df: expected a positive integer, got {df!r}")
    if not isinstance(t, (int, float)) or math.isnan(t):
        raise ValueError(f"t: expected a number, got {t!r}")
    if math.isinf(t):
        return 0.0
    theta = math.atan(abs(t) / math.sqrt(df))
    s, c2 = math.sin(theta), math.cos(theta) ** 2
    term, total = 1.0, 1.0
    if df % 2:  # odd: terms (2 4 ... 2j) / (3 5 ... 2j+1) c^2j for j < (df - 1) / 2
        for j in range(1, (df - 1) // 2):
            term *= c2 * (2 * j) / (2 * j + 1)
            total += term
        inside = (2 / math.pi) * (theta + (s * math.cos(theta) * total if df > 1 else 0.0))
    else:  # even: terms (1 3 ... 2j-1) / (2 4 ... 2j) c^2j for j < df / 2
        for j in range(1, df // 2):
            term *= c2 * (2 * j - 1) / (2 * j)
            total += term
        inside = s * total
    return min(1.0, max(0.0, 1.0 - inside))


def paired_difference(base: Sequence[float], other: Sequence[float]) -> dict:
    """``other - base`` run by run: the differences, their mean, its standard error, t, p and the count ahead.

    The standard error is the sample sd of the differences (ddof 1) over sqrt(R); with R = 1, or differences
    that are all equal, there is no spread to test against, and se, t and p are ``None``.

    >>> d = paired_difference([0.5, 0.6, 0.7], [0.6, 0.6, 0.9])
    >>> d["differences"], d["mean"], d["ahead"], round(d["se"], 4), round(d["t"], 3)
    ([0.1, 0.0, 0.2], 0.1, 2, 0.0577, 1.732)

    Raises:
        ValueError: when the blocks have other numbers of runs (they do not pair), or none.
    """
    if len(base) != len(other) or not base:
        raise ValueError(f"expected two blocks of the same number of runs (at least 1) to pair, got "
                         f"{len(base)} and {len(other)}")
    diffs = [round(float(o) - float(b), 12) for b, o in zip(base, other)]
    n = len(diffs)
    mean = sum(diffs) / n
    out: dict = {"runs": n, "differences": diffs, "mean": round(mean, 12), "ahead": sum(d > 0 for d in diffs),
                 "behind": sum(d < 0 for d in diffs), "se": None, "t": None, "p": None}
    if n > 1 and max(diffs) != min(diffs):  # equal differences: a mean's rounding is no spread to test against
        se = math.sqrt(sum((d - mean) ** 2 for d in diffs) / (n - 1)) / math.sqrt(n)
        out |= {"se": se, "t": mean / se, "p": two_sided_t_p(mean / se, n - 1)}
    return out
