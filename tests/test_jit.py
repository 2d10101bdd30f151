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
