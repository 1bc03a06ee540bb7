"""Counter-based random draws: every draw a pure function of what it is for.

The engine's radio draws are keyed, not streamed: the shadowing a vehicle
meets at a place, the fading of one frame, whether that frame decodes, are
each a hash of (run seed, vehicle, RSU, place or tick, purpose). So

- a vehicle meets the same radio landscape whatever the controller makes it
  do (a slower vehicle reaches the same shadowing at the same place), which
  makes a traced drive a controller-independent case (the regression
  corpus), and an IVU and the oracle IVU comparable approach by approach;
- results do not depend on chunking, on workers, or on which other vehicles
  are on the road, and one vehicle of a million-vehicle run can be simulated
  alone and gives the same drive.

The hash is Chris Wellons' ``lowbias32`` (public domain, from his "Hash
Prospector" write-up), applied in a chain over the key's words; every
operation is done in 64-bit signed integers and masked to 32 bits, so that
the compiled (Numba) and the plain-Python versions give the same bits.
Uniforms take 53 bits from two hashes; other distributions come by
inverse-CDF sampling from a quantile table (:func:`quantile_table`: the
normal's here, a fading model's from :mod:`rfbump.radio.fading`), which is
exact but for the table's linear interpolation and its ends (5.2 sigma for
the normal). Quality is ample for a simulation (the tests check
moments and independence); this is not a cryptographic generator.

Keys: ``seed`` is split into two 32-bit words; ``a``, ``b``, ``c`` are any
non-negative integers below :math:`2^{32}` (vehicle, RSU and purpose, place
or tick, ...).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.special import ndtri as _norm_ppf

from rfbump.jit import jit, jit_inline

MASK32 = 0xFFFFFFFF
_TWO53 = 9007199254740992.0
_TWO26 = 67108864

#: Purposes (the low bits of a key word), so that draws for different uses never share a key.
P_SHADOW = 1
P_FADE = 2
P_DECODE = 3
P_BLOCK_LOS = 4
P_BLOCK_LOSS = 5
P_SITE = 7
P_MARKER = 8
P_GNSS = 9
P_ODO = 10
P_SPOOF = 11
P_RECEIVER = 12
N_PURPOSES = 16


@jit_inline
def h32(x: int) -> int:
    """``lowbias32`` of the low 32 bits of ``x`` (a 32-bit value in an int64)."""
    x &= MASK32
    x ^= x >> 16
    x = (x * 0x7FEB352D) & MASK32
    x ^= x >> 15
    x = (x * 0x846CA68B) & MASK32
    x ^= x >> 16
    return x


@jit_inline
def key(seed: int, a: int, b: int, c: int) -> int:
    """One 32-bit key from a 64-bit seed and three words."""
    lo = seed & MASK32
    hi = (seed >> 32) & MASK32
    k = h32(lo ^ 0x9E3779B9)
    k = h32(k ^ (a & MASK32))
    k = h32(k ^ (b & MASK32))
    k = h32(k ^ (c & MASK32))
    return h32(k ^ hi)


@jit_inline
def uniform(k: int) -> float:
    """A uniform draw in the open interval (0, 1) from key ``k``."""
    h1 = h32(k ^ 0x68E31DA4)
    h2 = h32(k ^ 0xB5297A4D)
    return ((h1 >> 5) * _TWO26 + (h2 >> 6) + 0.5) / _TWO53


#: Quantile tables are sampled on a uniform grid of :math:`t = \\ln(u / (1 - u))`
#: (fine in both tails: :math:`u` from 1.1e-7 to 1 - 1.1e-7), linearly interpolated.
LOGIT_LO = -16.0
LOGIT_HI = 16.0
LOGIT_POINTS = 2049


def logit_grid() -> npt.NDArray[np.float64]:
    """The :math:`u` values of a quantile table's points."""
    t = np.linspace(LOGIT_LO, LOGIT_HI, LOGIT_POINTS)
    return np.asarray(1.0 / (1.0 + np.exp(-t)))


def quantile_table(ppf: Any) -> npt.NDArray[np.float64]:
    """``ppf`` (a quantile function) tabulated on :func:`logit_grid`."""
    return np.ascontiguousarray(np.asarray(ppf(logit_grid()), dtype=np.float64))


NORMAL_TABLE = quantile_table(_norm_ppf)


@jit_inline
def from_table(table: Any, u: float) -> float:
    """The quantile of ``u`` in (0, 1) from a :func:`quantile_table` (inverse-CDF sampling).

    Tails beyond the table's ends (probability 1.1e-7 each) take its end values.
    """
    t = math.log(u / (1.0 - u))
    pos = (t - LOGIT_LO) * ((LOGIT_POINTS - 1) / (LOGIT_HI - LOGIT_LO))
    if pos <= 0.0:
        return float(table[0])
    if pos >= LOGIT_POINTS - 1:
        return float(table[LOGIT_POINTS - 1])
    j = int(pos)
    f = pos - j
    return float(table[j] * (1.0 - f) + table[j + 1] * f)


@jit_inline
def normal(k: int) -> float:
    """One standard normal draw from key ``k`` (:data:`NORMAL_TABLE`, to 5.2 sigma)."""
    return from_table(NORMAL_TABLE, uniform(k))


@jit
def _fill_normals(
    seed: int,
    a: npt.NDArray[np.int64],
    b: int,
    c: npt.NDArray[np.int64],
    out: npt.NDArray[np.float64],
) -> None:
    for i in range(a.shape[0]):
        out[i] = normal(key(seed, a[i], b, c[i]))


def normals(seed: int, a: npt.ArrayLike, b: int, c: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Vectorized :func:`normal` over arrays of ``a`` and ``c`` (for set-up code)."""
    aa, cc = np.broadcast_arrays(np.asarray(a, dtype=np.int64), np.asarray(c, dtype=np.int64))
    out = np.empty(aa.size)
    _fill_normals(
        int(seed), np.ascontiguousarray(aa.ravel()), int(b), np.ascontiguousarray(cc.ravel()), out
    )
    return out.reshape(aa.shape)
