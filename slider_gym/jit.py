"""The compile decorator of the numerical core's allocation-free kernels.

:func:`kernel` compiles a function with numba's ``njit``, cached on disk, and without
numba's runtime (NRT). Without the runtime a kernel cannot allocate: a function that
creates an array, a list or a string does not compile. The per-period kernels (the
plant, the barriers, the QP) take their scratch from the caller, so their cost is
arithmetic only, and this decorator makes that a compile-time property rather than a
convention.

``_nrt`` is a private option of numba (``numba.core.cpu.CPUTargetOptions``). This
module is the only place that names it. If an installed numba no longer knows the
option, :func:`kernel` falls back to a plain cached ``njit`` (the kernels compute the
same; only the no-allocation check is lost) and warns once, and :data:`NRT_FREE` is
``False``. ``tests/test_jit.py`` fails in that case, and also if numba accepts the
option but stops honouring it (an allocating kernel that compiles).
"""

from __future__ import annotations

import warnings

from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic
from numba.np.arrayobj import populate_array


__all__ = ["NRT_FREE", "entry_point", "kernel", "stack_array"]


def _nrt_option_known() -> bool:
    """Whether the installed numba's CPU target accepts the private ``_nrt`` option."""
    try:
        from numba.core.cpu import CPUTargetOptions
    except ImportError:  # pragma: no cover - a numba that moved its options
        return False
    return hasattr(CPUTargetOptions, "_nrt")


NRT_FREE: bool = _nrt_option_known()
"""``True`` when :func:`kernel` compiles without numba's runtime, so an allocation fails to compile."""

if not NRT_FREE:  # pragma: no cover - depends on the installed numba
    warnings.warn("this numba does not accept the _nrt option: the core's kernels compile with numba's runtime, "
                  "so the no-allocation check is off (results are unaffected)", RuntimeWarning, stacklevel=2)


def kernel(fn):
    """Compile ``fn`` as an allocation-free kernel: ``njit(cache=True)`` without numba's runtime.

    Use it for functions called every control period. A kernel may call other kernels
    and plain ``njit`` functions that do not allocate.
    """
    if NRT_FREE:
        return njit(cache=True, _nrt=False)(fn)
    return njit(cache=True)(fn)  # pragma: no cover - see NRT_FREE


def entry_point(dispatcher, signature: tuple):
    """The compiled function of ``dispatcher`` (a numba ``njit`` function) for the argument types ``signature``,
    called without numba's dispatch: ``dispatcher.compile(signature)`` (from the disk cache where it is there),
    whose return is the compiled code's own Python entry.

    Why: the dispatcher finds the types of every argument and looks the specialization up at each call, about a
    third of a call's cost with seven arguments (``benchmarks/bench_breakdown.py``, "numba dispatch"). The entry
    skips that, and so it does not check the types: an argument of another dtype, of another number of dimensions
    or of non-native byte order is misread, not refused. Call it only with arguments checked to have exactly the
    types of ``signature``. An array type of layout ``"A"`` reads any strides.

    Where the installed numba's ``compile`` returns no callable, this returns ``dispatcher`` itself (the same
    answers, with the dispatch's cost).
    """
    try:
        entry = dispatcher.compile(signature)
    except (AttributeError, TypeError):  # pragma: no cover - a numba whose dispatchers compile otherwise
        return dispatcher
    return entry if callable(entry) else dispatcher  # pragma: no branch


@intrinsic
def stack_array(typingctx, n):
    """A float64 array of ``n`` entries on the stack of the compiled function that calls it: scratch that a
    :func:`kernel` takes without allocating (a heap allocation and its release cost about a tenth of a
    projection).

    ``n`` must be an integer known at compile time (a literal or a module constant). The entries are undefined,
    as ``np.empty``'s; the array lives until the calling function returns, so it must not be returned or kept
    (it has no owner that numba's runtime could count). Views of it (slices, ``.view(np.int64)``) are the same
    memory. The room is reserved once per call, in the caller's entry block, however often the call runs.
    """
    if not isinstance(n, types.IntegerLiteral) or n.literal_value < 1:
        return None
    size = n.literal_value
    array_type = types.Array(types.float64, 1, "C")

    def codegen(context, builder, signature, args):
        data = cgutils.alloca_once(builder, context.get_value_type(types.float64), size=size)
        ary = context.make_array(array_type)(context, builder)
        itemsize = context.get_constant(types.intp, 8)
        populate_array(ary, data=data, shape=cgutils.pack_array(builder, [context.get_constant(types.intp, size)]),
                       strides=cgutils.pack_array(builder, [itemsize]), itemsize=itemsize, meminfo=None)
        return ary._getvalue()

    return array_type(n), codegen
