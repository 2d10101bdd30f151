"""The one compile decorator of the core's allocation-free kernels (slider_gym.jit)."""
from __future__ import annotations

import numpy as np
import pytest
from numba.core.errors import TypingError

from slider_gym import jit


def test_numba_accepts_the_no_runtime_option():
    """The installed numba knows ``_nrt``; if this fails, the kernels run with the runtime (see jit.NRT_FREE)."""
    assert jit.NRT_FREE


def test_a_kernel_that_allocates_does_not_compile():
    """numba honours the option: an allocation inside a kernel is a compile error, not a silent allocation."""

    def allocates(n):
        return np.zeros(n).sum()

    with pytest.raises(TypingError):
        jit.kernel(allocates)(3)


def test_a_kernel_without_allocation_compiles_and_computes():
    def axpy(a, x, y):
        for i in range(x.shape[0]):
            y[i] += a * x[i]

    x, y = np.arange(4.0), np.ones(4)
    jit.kernel(axpy)(2.0, x, y)
    assert y.tolist() == [1.0, 3.0, 5.0, 7.0]


def test_the_option_is_named_in_one_module_only():
    """``_nrt`` is private to numba; the core names it only in slider_gym/jit.py."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    named = [p.relative_to(root).as_posix() for d in ("slider_gym", "shields", "agents", "experiments")
             for p in (root / d).rglob("*.py") if "_nrt" in p.read_text()]
    assert named == ["slider_gym/jit.py"]


def _stack_scratch(x, out):
    w = jit.stack_array(40)
    wi = w[32:40].view(np.int64)
    for i in range(32):
        w[i] = x * i
    for i in range(8):
        wi[i] = i * i
    s = 0.0
    for i in range(32):
        s += w[i]
    out[0], out[1] = s, wi[7]
    return w.shape[0]


def test_stack_array_is_scratch_a_kernel_takes_without_allocating():
    """jit.stack_array gives a kernel (no runtime: an allocation would not compile) an array of the stated size
    on its stack, writable, its views the same memory; the size must be known at compile time."""
    f = jit.kernel(_stack_scratch)
    out = np.zeros(2)
    assert f(2.0, out) == 40
    assert out.tolist() == [2.0 * sum(range(32)), 49.0]
    f(3.0, out)
    assert out.tolist() == [3.0 * sum(range(32)), 49.0]
    with pytest.raises(TypingError):
        jit.kernel(lambda n: jit.stack_array(n).shape[0])(5)


def test_an_entry_point_is_the_compiled_function_without_the_dispatch():
    """jit.entry_point gives a callable other than the dispatcher (numba's compile returns its entry) that computes
    what the dispatcher does, for the types it was asked for (strided arrays with layout "A")."""
    from numba import njit, types

    @njit
    def weighted(x, w):
        return (x * w).sum(), x.shape[0]

    entry = jit.entry_point(weighted, (types.float64[:], types.float64))
    assert entry is not weighted and callable(entry)
    x = np.arange(10.0)[::3]
    assert entry(x, 0.5) == weighted(x, 0.5) == (9.0, 4)
