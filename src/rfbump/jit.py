"""Optional Numba compilation for the pure core's per-element loops.

:func:`jit` compiles a function with Numba when it is installed (the ``sim``
and ``sumo`` extras bring it) and returns it unchanged otherwise, so the very
same Python code runs either way and gives the same results; compiled, it is
hundreds of times faster. :data:`HAVE_NUMBA` says which.

Compiled functions are cached on disk (``cache=True``), release the GIL
(``nogil``) and follow NumPy's floating-point rules (``error_model="numpy"``:
a division by zero gives ``inf`` or NaN, not an exception), with no fast-math,
so NaN propagates exactly as in NumPy.

:func:`float_bits` and :func:`bits_float` reinterpret a double's IEEE 754 bits
as an integer and back: compiled, a register move; in plain Python, through
:mod:`struct`, with the same result.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any, TypeVar

_F = TypeVar("_F", bound=Callable[..., Any])

try:
    import numba

    _numba: Any = numba
    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only without the extra
    _numba = None
    HAVE_NUMBA = False

_HAVE_NRT_OPTION = False
if _numba is not None:
    try:
        from numba.core.cpu import CPUTargetOptions

        # Unknown options fail only at the first compilation; check for this one here.
        _HAVE_NRT_OPTION = hasattr(CPUTargetOptions, "_nrt")
    except ImportError:  # pragma: no cover - another layout of Numba's modules
        pass


def jit(fn: _F) -> _F:
    """Compile ``fn`` with Numba if available, else return it as it is."""
    if _numba is None:  # pragma: no cover
        return fn
    compiled: Any = _numba.njit(cache=True, nogil=True, error_model="numpy")(fn)
    return compiled  # type: ignore[no-any-return]


def jit_inline(fn: _F) -> _F:
    """:func:`jit`, inlined into its callers at Numba's IR level.

    For helpers that take arrays and are called once per element: a call
    between compiled functions costs a reference-count increment and decrement
    (atomic operations) for every array argument, which for a helper taking
    twenty arrays is hundreds of nanoseconds, more than its arithmetic.
    Inlined, the caller's arrays are used directly. (A compiled function is
    still callable on its own.)
    """
    if _numba is None:  # pragma: no cover
        return fn
    compiled: Any = _numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")(fn)
    return compiled  # type: ignore[no-any-return]


def jit_nrt_free(fn: _F) -> _F:
    """:func:`jit` with Numba's reference counting of arrays (NRT) switched off.

    For a loop over arrays its caller owns and that allocates none (Numba
    refuses to compile an allocation without NRT, so nothing can leak): every
    array a :func:`jit_inline` helper takes is a new variable at each call, and
    with NRT each costs an atomic increment and decrement. In the IVU kernel's
    loop that was more than half its time (session 13, ``perf`` with a map of
    Numba's code: the two atomic instructions of ``NRT_incref``/``NRT_decref``;
    switched off, 1.7x faster, results bit-identical). ``_nrt`` is a private
    option of Numba's (0.68 has it); a Numba without it gets :func:`jit`.
    """
    if _numba is None:  # pragma: no cover
        return fn
    if not _HAVE_NRT_OPTION:  # pragma: no cover - a Numba without the option
        return jit(fn)
    compiled: Any = _numba.njit(cache=True, nogil=True, error_model="numpy", _nrt=False)(fn)
    return compiled  # type: ignore[no-any-return]


def jit_leaf(fn: _F) -> _F:
    """:func:`jit` with NRT off (as :func:`jit_nrt_free`), called by its callers, not inlined.

    For heavy helpers on rare paths: a slot opening, a marker's fix, a regrid, a
    GNSS epoch. Numba inlines at its IR level by deep-copying the callee's IR into
    every call site, recursively, so inlining everything into the IVU's tick made its
    first compilation on a fresh tree take 153 s (a profile: most of it in
    ``copy.deepcopy`` of IR nodes, LLVM about 11 s). With these helpers called
    instead, 28 s; the tick costs the same (``benchmarks/bench_ivu.py``) and its
    results are bit-identical. Hot helpers stay :func:`jit_inline`: called, the
    per-frame RSSI update measured half as slow again (its arrays' strides and
    pointers are reloaded in the callee). A Numba without the ``_nrt`` option
    inlines them as before.
    """
    if _numba is None:  # pragma: no cover
        return fn
    if not _HAVE_NRT_OPTION:  # pragma: no cover - a Numba without the option
        return jit_inline(fn)
    compiled: Any = _numba.njit(cache=True, nogil=True, error_model="numpy", _nrt=False)(fn)
    return compiled  # type: ignore[no-any-return]


_PACK = struct.Struct("<d")
_UNPACK = struct.Struct("<q")


def float_bits(x: float) -> int:
    """The IEEE 754 bits of the double ``x``, as a signed 64-bit integer.

    Compiled, a single register move (an LLVM ``bitcast``), so a helper built on
    it (:func:`rfbump.ivu.belief.pow_neg`) has no call in it; in plain Python the
    same bits through :mod:`struct`, so both give the same result.
    """
    return int(_UNPACK.unpack(_PACK.pack(x))[0])


def bits_float(b: int) -> float:
    """The double whose IEEE 754 bits are ``b`` (the inverse of :func:`float_bits`)."""
    return float(_PACK.unpack(_UNPACK.pack(b))[0])


if _numba is not None:
    from llvmlite import ir as _ir
    from numba.core import types as _types
    from numba.extending import intrinsic as _intrinsic
    from numba.extending import overload as _overload

    def _to_int(typingctx: Any, x: Any) -> Any:
        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            return builder.bitcast(args[0], _ir.IntType(64))

        return _types.int64(_types.float64), codegen

    def _to_float(typingctx: Any, b: Any) -> Any:
        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            return builder.bitcast(args[0], _ir.DoubleType())

        return _types.float64(_types.int64), codegen

    # Typed as Any: an intrinsic takes its typing context implicitly.
    _bitcast_to_int: Any = _intrinsic(_to_int)
    _bitcast_to_float: Any = _intrinsic(_to_float)

    @_overload(float_bits, inline="always")
    def _float_bits_compiled(x):  # type: ignore[no-untyped-def]  # Numba matches the names
        if x == _types.float64:
            return lambda x: _bitcast_to_int(x)
        return None

    @_overload(bits_float, inline="always")
    def _bits_float_compiled(b):  # type: ignore[no-untyped-def]
        if b == _types.int64:
            return lambda b: _bitcast_to_float(b)
        return None
