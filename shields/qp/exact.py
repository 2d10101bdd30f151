"""Exact arithmetic for the QP: norms without over- or underflow, error-free transformations and expansions.

The bottom of :mod:`shields.qp`: the active-set solver (:mod:`shields.qp.active_set`) and the relaxed
QP's polish (:mod:`shields.qp.relaxed`) evaluate the quantities that a large ``u_p`` multiplies (dot
products, 2x2 minors, 3x3 determinants) with these functions, exactly, and round them once. Every function
here is a compiled kernel; those that accumulate an expansion take its room as their last argument ``ex``
(float64 scratch, its size stated in each docstring).
"""

from __future__ import annotations

import math

from numba import njit

from slider_gym.jit import kernel


@njit(cache=True, inline="always")
def norm3(x, y, z):
    """Euclidean norm of (x, y, z) without underflow or overflow of the squares."""
    m = max(abs(x), abs(y), abs(z))
    if m == 0.0 or not math.isfinite(m):
        return m
    x, y, z = x / m, y / m, z / m
    return m * math.sqrt(x * x + y * y + z * z)


@njit(cache=True, inline="always")
def safe_norm3(x, y, z):
    """:func:`norm3`, with one square root and no division when the squares neither under- nor overflow."""
    s = x * x + y * y + z * z
    if 1e-280 < s < 1e280:
        return math.sqrt(s)
    return norm3(x, y, z)


@njit(cache=True)
def all_finite(x):
    """Whether every entry of the 1-D array ``x`` is finite (cheaper than numpy for small arrays)."""
    for v in x:
        if not math.isfinite(v):
            return False
    return True


# ----------------------------------------------------------------- exact arithmetic
# Error-free transformations (Dekker, Knuth) and Shewchuk's expansions: a sum of
# products of doubles is accumulated exactly as a non-overlapping expansion and
# rounded once. Valid for factors below 2**996 in magnitude (no overflow in the
# split); the solver only passes scaled data (normalised rows, |w| <= 1, cross
# products of rows: |entries| <= 2). Underflow costs at most a few multiples of
# 2**-1074 absolute in the scaled units, i.e. below 1e-15 in u at any scale.
_SPLITTER = 134217729.0  # 2**27 + 1


@njit(cache=True, inline="always")
def two_sum(a, b):
    """``s + e == a + b`` exactly, ``s = fl(a + b)``."""
    s = a + b
    bv = s - a
    return s, (a - (s - bv)) + (b - bv)


@njit(cache=True, inline="always")
def two_prod(a, b):
    """``p + e == a * b`` exactly (barring underflow), ``p = fl(a * b)``."""
    p = a * b
    t = _SPLITTER * a
    ah = t - (t - a)
    al = a - ah
    t = _SPLITTER * b
    bh = t - (t - b)
    bl = b - bh
    return p, ((ah * bh - p) + ah * bl + al * bh) + al * bl


@kernel
def grow_expansion(ex, m, x):
    """Add ``x`` to the non-overlapping expansion ``ex[:m]`` exactly (Grow-Expansion, zeros dropped); new length."""
    if x == 0.0:
        return m
    q = x
    k = 0
    for i in range(m):
        q, hh = two_sum(q, ex[i])
        if hh != 0.0:
            ex[k] = hh
            k += 1
    if q != 0.0:
        ex[k] = q
        k += 1
    return k


@kernel
def add_product(ex, m, x, y):
    """Add the product ``x y`` to the expansion ``ex[:m]`` exactly; new length."""
    p, q = two_prod(x, y)
    return grow_expansion(ex, grow_expansion(ex, m, q), p)


@kernel
def add_triple(ex, m, x, y, z):
    """Add the product ``x y z`` to the expansion ``ex[:m]`` exactly (``x`` times the exact ``y z``); new length."""
    p, q = two_prod(y, z)
    return add_product(ex, add_product(ex, m, x, q), x, p)


@kernel
def expansion_value(ex, m):
    """The expansion ``ex[:m]`` rounded: its components summed from the smallest."""
    s = 0.0
    for i in range(m):
        s += ex[i]
    return s


@kernel
def dot3_exact(x0, x1, x2, y0, y1, y2, c, ex):
    """``x . y + c`` computed exactly and rounded once (``ex``: room for 7 components)."""
    m = grow_expansion(ex, 0, c)
    m = add_product(ex, m, x0, y0)
    m = add_product(ex, m, x1, y1)
    m = add_product(ex, m, x2, y2)
    return expansion_value(ex, m)


@kernel
def det3_exact(r0, r1, r2, s0, s1, s2, t0, t1, t2, ex):
    """``det[r; s; t]`` computed exactly and rounded once (``ex``: room for 24 components)."""
    m = add_triple(ex, 0, r0, s1, t2)
    m = add_triple(ex, m, -r0, s2, t1)
    m = add_triple(ex, m, r1, s2, t0)
    m = add_triple(ex, m, -r1, s0, t2)
    m = add_triple(ex, m, r2, s0, t1)
    m = add_triple(ex, m, -r2, s1, t0)
    return expansion_value(ex, m)


@kernel
def minor_exact(x, y, u, v, ex):
    """``x y - u v`` computed exactly and rounded once."""
    return expansion_value(ex, add_product(ex, add_product(ex, 0, x, y), -u, v))
