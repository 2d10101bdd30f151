"""NumPy's PCG64 bit generator, compiled, on a plain state array: the vector environment's randomness.

A vector environment of N copies of :class:`slider_gym.env.SliderDockEnv` must draw
exactly what the N single environments draw, each from its own
``np.random.Generator(PCG64)`` (``env.np_random``). The draws at a reset (the start,
the plant) stay in Python on those very generators; the one draw made every control
period, the state estimate's error, runs inside the compiled period loop, which
cannot call a Python generator. So the generator's 256-bit state ``(state, inc)``
is copied into a row of a ``(N, 4)`` uint64 array (:func:`pack`), advanced there by
:func:`next_double`, and copied back before Python draws from it again
(:func:`unpack`).

:func:`next_double` is NumPy's ``pcg64_next64`` (PCG XSL-RR 128/64: one step of the
128-bit LCG, then the output permutation) followed by ``next_double``'s
``(x >> 11) * 2**-53``, and :func:`uniform` is ``Generator.uniform``'s
``low + (high - low) * next_double``: the same numbers, bit for bit
(``tests/test_vector_env.py`` checks them against NumPy). Only doubles are drawn
here, so the generator's buffered 32-bit half (``has_uint32``, ``uinteger``), which
``Generator.integers`` and ``choice`` use, is never touched and stays with the
Python generator.

Row layout: ``(state >> 64, state & M, inc >> 64, inc & M)``, ``M = 2**64 - 1``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from slider_gym.jit import kernel

_MASK = (1 << 64) - 1
_MULT_HI = np.uint64(2549297995355413924)  # PCG_DEFAULT_MULTIPLIER_128 >> 64
_MULT_LO = np.uint64(4865540595714422341)  # PCG_DEFAULT_MULTIPLIER_128 & M
_LO32 = np.uint64(0xFFFFFFFF)
_S32 = np.uint64(32)
_S11 = np.uint64(11)
_S58 = np.uint64(58)
_S63 = np.uint64(63)
_ONE = np.uint64(1)
_ZERO = np.uint64(0)
_INV53 = 1.0 / 9007199254740992.0  # 2**-53


def pack(generator: np.random.Generator, out: np.ndarray) -> None:
    """Copy ``generator``'s PCG64 state into ``out`` (4,) uint64."""
    st = generator.bit_generator.state
    if st["bit_generator"] != "PCG64":
        raise TypeError(f"expected a PCG64 generator, got {st['bit_generator']}")
    s, inc = st["state"]["state"], st["state"]["inc"]
    out[0], out[1], out[2], out[3] = s >> 64, s & _MASK, inc >> 64, inc & _MASK


def unpack(row: np.ndarray, generator: np.random.Generator) -> None:
    """Set ``generator``'s PCG64 state from ``row`` (4,) uint64; its buffered 32-bit half is kept."""
    st = generator.bit_generator.state
    st["state"] = {"state": (int(row[0]) << 64) | int(row[1]), "inc": (int(row[2]) << 64) | int(row[3])}
    generator.bit_generator.state = st


@njit(cache=True, inline="always")
def _mulhi(a, b):
    """The high 64 bits of the 128-bit product of two uint64."""
    a_lo, a_hi = a & _LO32, a >> _S32
    b_lo, b_hi = b & _LO32, b >> _S32
    p0 = a_lo * b_lo
    p1 = a_lo * b_hi
    p2 = a_hi * b_lo
    p3 = a_hi * b_hi
    carry = ((p0 >> _S32) + (p1 & _LO32) + (p2 & _LO32)) >> _S32
    return p3 + (p1 >> _S32) + (p2 >> _S32) + carry


@kernel
def next_uint64(row):
    """Advance the PCG64 state ``row`` (4,) uint64 by one step and return its 64-bit output."""
    s_hi, s_lo, i_hi, i_lo = row[0], row[1], row[2], row[3]
    # state = state * MULT + inc (mod 2**128)
    lo = s_lo * _MULT_LO
    hi = _mulhi(s_lo, _MULT_LO) + s_hi * _MULT_LO + s_lo * _MULT_HI
    new_lo = lo + i_lo
    carry = _ONE if new_lo < lo else _ZERO
    new_hi = hi + i_hi + carry
    row[0], row[1] = new_hi, new_lo
    # XSL-RR output: rotate (hi ^ lo) right by the top 6 bits of the state
    x = new_hi ^ new_lo
    rot = new_hi >> _S58
    return (x >> rot) | (x << ((_ZERO - rot) & _S63))


@kernel
def next_double(row):
    """A double uniform on [0, 1) from the PCG64 state ``row``, as NumPy's ``Generator.random()``."""
    return float(next_uint64(row) >> _S11) * _INV53


@kernel
def uniform(row, low, high):
    """``Generator.uniform(low, high)`` on the PCG64 state ``row``: ``low + (high - low) * next_double``."""
    return low + (high - low) * next_double(row)
