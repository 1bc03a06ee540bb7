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
Uniforms take 53 bits from two hashes; normals come in pairs from the
Box-Muller transform. Quality is ample for a simulation (the tests check
moments and independence); this is not a cryptographic generator.

Keys: ``seed`` is split into two 32-bit words; ``a``, ``b``, ``c`` are any
non-negative integers below :math:`2^{32}` (vehicle, RSU and purpose, place
or tick, ...).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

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
P_GAMMA = 6
P_SITE = 7
P_MARKER = 8
P_GNSS = 9
P_ODO = 10
P_SPOOF = 11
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


@jit_inline
def normal_pair(k: int) -> tuple[float, float]:
    """Two independent standard normal draws from key ``k`` (Box-Muller)."""
    u1 = uniform(k)
    u2 = uniform(h32(k ^ 0x1B56C4E9))
    r = math.sqrt(-2.0 * math.log(u1))
    th = 2.0 * math.pi * u2
    return r * math.cos(th), r * math.sin(th)


@jit_inline
def normal(k: int) -> float:
    """One standard normal draw from key ``k``."""
    return normal_pair(k)[0]


@jit_inline
def gamma_unit(shape: float, k: int) -> float:
    """A draw from :math:`\\Gamma(m, 1/m)` (mean 1), key ``k`` (Marsaglia and Tsang 2000).

    Shapes below 1 use the boost :math:`X U^{1/m}` with :math:`X \\sim \\Gamma(m + 1)`.
    The rejection loop draws from keys ``k``, ``h32(k + 1)``, ... in turn.
    """
    m = shape
    boost = 1.0
    if m < 1.0:
        boost = uniform(h32(k ^ 0x2545F491)) ** (1.0 / m)
        m += 1.0
    d = m - 1.0 / 3.0
    c = 1.0 / math.sqrt(9.0 * d)
    kk = k
    for _ in range(64):
        z = normal(kk)
        v = 1.0 + c * z
        if v > 0.0:
            v = v * v * v
            u = uniform(h32(kk ^ 0x3C6EF372))
            if math.log(u) < 0.5 * z * z + d - d * v + d * math.log(v):
                return boost * d * v / shape
        kk = h32(kk + 1)
    return boost * d / shape  # pragma: no cover - 64 rejections in a row (p < 1e-60)


@jit
def _fill_normals(seed: int, a: npt.NDArray[np.int64], b: int, c: npt.NDArray[np.int64], out: npt.NDArray[np.float64]) -> None:
    for i in range(a.shape[0]):
        out[i] = normal(key(seed, a[i], b, c[i]))


def normals(seed: int, a: npt.ArrayLike, b: int, c: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Vectorized :func:`normal` over arrays of ``a`` and ``c`` (for set-up code)."""
    aa, cc = np.broadcast_arrays(np.asarray(a, dtype=np.int64), np.asarray(c, dtype=np.int64))
    out = np.empty(aa.size)
    _fill_normals(int(seed), np.ascontiguousarray(aa.ravel()), int(b), np.ascontiguousarray(cc.ravel()), out)
    return out.reshape(aa.shape)
