"""Chi-square quantiles for integer degrees of freedom (the gates and the divergence test; pure).

``scipy.special.chdtri`` would do, but importing ``scipy.special`` costs 0.4-0.7 s (under load),
a third of ``oitrack replay``'s start, for a handful of numbers per run. For an integer ``k`` the
survival function has a closed form (Abramowitz & Stegun 26.4.4-26.4.5), with ``h = x / 2``::

    k = 2m:      Q(x) = exp(-h) sum_{i=0}^{m-1} h^i / i!
    k = 2m + 1:  Q(x) = erfc(sqrt(h)) + exp(-h) sum_{i=1}^{m} h^(i - 1/2) / Gamma(i + 1/2)

(terms summed in log space, so no term under- or overflows), and ``Q'(x) = -pdf(x)``; the quantile
``Q(x) = alpha`` is found by Newton's method inside a bisection bracket, to a few ulps
(``tests/fusion/test_chi2.py`` checks it against ``scipy.special.chdtri``).
"""
from __future__ import annotations

import math


def _log_terms_sum(log_terms: list[float]) -> float:
    if not log_terms:
        return -math.inf
    top = max(log_terms)
    return top + math.log(math.fsum(math.exp(t - top) for t in log_terms))


def chi2_sf(x: float, dof: int) -> float:
    """``P(X > x)`` for ``X ~ chi^2(dof)``, ``dof`` a positive integer."""
    if dof < 1 or int(dof) != dof:
        raise ValueError(f"dof must be a positive integer, got {dof!r}")
    if not x > 0.0:
        return 1.0
    h = 0.5 * x
    lh = math.log(h)
    m = int(dof) // 2
    if dof % 2 == 0:
        return math.exp(_log_terms_sum([-h + i * lh - math.lgamma(i + 1.0) for i in range(m)]))
    tail = _log_terms_sum([-h + (i - 0.5) * lh - math.lgamma(i + 0.5) for i in range(1, m + 1)])
    return math.erfc(math.sqrt(h)) + math.exp(tail)


def chi2_pdf(x: float, dof: int) -> float:
    """Density of ``chi^2(dof)`` at ``x > 0``."""
    k2 = 0.5 * dof
    return math.exp((k2 - 1.0) * math.log(x) - 0.5 * x - k2 * math.log(2.0) - math.lgamma(k2))


def chi2_isf(alpha: float, dof: int) -> float:
    """The ``x`` with ``P(X > x) = alpha`` for ``X ~ chi^2(dof)`` (as ``scipy.special.chdtri(dof,
    alpha)``), ``0 < alpha < 1``."""
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha must be in (0, 1), got {alpha!r}")
    chi2_sf(1.0, dof)  # validates dof
    lo, hi = 0.0, float(dof) + 10.0
    while chi2_sf(hi, dof) > alpha:
        lo, hi = hi, 2.0 * hi
    # Wilson-Hilferty start, clipped into the bracket
    z = math.sqrt(2.0) * _erfcinv(2.0 * alpha)
    c = 2.0 / (9.0 * dof)
    x = min(max(dof * (1.0 - c + z * math.sqrt(c)) ** 3, lo + 1e-3 * (hi - lo)), hi)
    for _ in range(200):
        g = chi2_sf(x, dof) - alpha
        if g > 0.0:
            lo = x
        else:
            hi = x
        pdf = chi2_pdf(x, dof) if x > 0.0 else 0.0
        xn = x + g / pdf if pdf > 0.0 else math.nan
        if not lo < xn < hi:  # Newton left the bracket (or the density underflowed): bisect
            xn = 0.5 * (lo + hi)
        if abs(xn - x) <= 4.0 * math.ulp(x) or hi - lo <= 4.0 * math.ulp(hi):
            return xn
        x = xn
    return x


def _erfcinv(y: float) -> float:
    """Inverse of ``erfc`` on ``(0, 2)`` by Newton from a rough start (only a starting point above)."""
    x = 0.0 if y == 1.0 else math.copysign(math.sqrt(max(-math.log(min(y, 2.0 - y) / 2.0), 0.0)), 1.0 - y)
    for _ in range(60):
        d = (math.erfc(x) - y) / (-2.0 / math.sqrt(math.pi) * math.exp(-x * x))
        x -= d
        if abs(d) < 1e-12 * max(1.0, abs(x)):
            break
    return x
