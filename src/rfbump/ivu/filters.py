"""The paper's RSSI smoothing filter, eq. (6), and its trend: approach or departure.

Eq. (6) is an FIR filter of order :math:`N` on the received signal strength
:math:`x[k]` [dBm]; the paper takes :math:`N = 2` (three taps,
:data:`rfbump.paper.FIR_ORDER`) and calls it a moving average, so its taps are
equal, :math:`b_i = 1/(N + 1)`:

.. math::

    y[k] = \\sum_{i=0}^{N} b_i\\, x[k - i] = \\frac{1}{N + 1} \\sum_{i=0}^{N} x[k - i]

Until :math:`N + 1` samples have arrived the output averages the samples seen
so far, so the first output equals the first input.

The paper reads the filtered RSSI's trend to tell whether the vehicle
approaches the RSU (the RSSI rises) or leaves it (it falls);
:func:`trend_direction` is that call over a lag of :math:`L` samples,

.. math:: \\delta[k] = \\operatorname{sign}\\big(y[k] - y[k - L]\\big)
    \\in \\{-1, 0, +1\\}.

Two forms of the filter share the same arithmetic:

- :func:`moving_average` filters whole sequences (replay, plots);
- :class:`FirBank` keeps one ring buffer per vehicle and advances the vehicles
  that received a sample this tick, in O(N) per vehicle and without a Python
  loop over vehicles (compiled with :func:`rfbump.jit.jit` when Numba is there).

Source: Agbolade, "Radio Frequency Speed Bumps for Near-Zero Speed Zone
Control in Nigeria", eq. (6) and the operation protocol (Fig. 4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from rfbump import paper
from rfbump.errors import ParameterError
from rfbump.jit import jit

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
Int8Array = npt.NDArray[np.int8]

#: Largest filter order accepted (a longer average is no longer the paper's filter).
MAX_ORDER = 64


def _check_order(order: int) -> None:
    if not isinstance(order, int) or isinstance(order, bool) or not 0 <= order <= MAX_ORDER:
        raise ParameterError("fir_order", order, f"an integer in [0, {MAX_ORDER}]")


def moving_average(x: npt.ArrayLike, order: int = paper.FIR_ORDER) -> FloatArray:
    """Filter a sequence with the causal moving average of eq. (6).

    Parameters
    ----------
    x
        Samples along the last axis, shape ``(..., k)`` [any unit, e.g. dBm].
    order
        Filter order :math:`N` (taps = N + 1); the paper's is 2.

    Returns
    -------
    numpy.ndarray
        Shape of ``x``; ``y[..., k]`` is the mean of ``x[..., max(0, k-N):k+1]``.

    Raises
    ------
    ParameterError
        If ``order`` is not an integer in [0, 64].
    """
    _check_order(order)
    arr = np.asarray(x, dtype=np.float64)
    k = arr.shape[-1]
    if k == 0:
        return arr.copy()
    # Running sums: sum_{i<=k} x[i]; the window's sum is the difference of two.
    csum = np.cumsum(arr, axis=-1)
    out = csum.copy()
    taps = order + 1
    if k > taps:
        out[..., taps:] = csum[..., taps:] - csum[..., :-taps]
    # Divide by the taps filled so far: min(k + 1, N + 1).
    counts = np.minimum(np.arange(1, k + 1), taps).astype(np.float64)
    return np.asarray(out / counts, dtype=np.float64)


def trend_direction(y: npt.ArrayLike, lag: int = 1) -> Int8Array:
    """The filtered RSSI's trend over ``lag`` samples: +1 approaching, -1 departing.

    .. math:: \\delta[k] = \\operatorname{sign}\\big(y[k] - y[k - L]\\big)

    Parameters
    ----------
    y
        Filtered RSSI along the last axis, shape ``(..., k)`` [dBm] (the
        output of :func:`moving_average`).
    lag
        :math:`L` [samples], >= 1.

    Returns
    -------
    numpy.ndarray
        int8, shape of ``y``: +1 where the RSSI rose over the last ``lag``
        samples (the RSU nears), -1 where it fell, 0 where it is unchanged,
        where either sample is NaN, and for the first ``lag`` samples (no call
        yet).
    """
    if not isinstance(lag, int) or isinstance(lag, bool) or lag < 1:
        raise ParameterError("lag", lag, "an integer >= 1 [samples]")
    arr = np.asarray(y, dtype=np.float64)
    out = np.zeros(arr.shape, dtype=np.int8)
    if arr.shape[-1] > lag:
        rise = arr[..., lag:] - arr[..., :-lag]
        out[..., lag:] = np.sign(np.where(np.isfinite(rise), rise, 0.0)).astype(np.int8)
    return out


# --- the compiled per-vehicle loops of FirBank -----------------------------------------
@jit
def _reset_rows(mask: Any, buf: Any, count: Any, head: Any) -> None:
    """Empty the ring of every row where ``mask`` is true."""
    for i in range(mask.shape[0]):
        if mask[i]:
            for k in range(buf.shape[1]):
                buf[i, k] = 0.0
            count[i] = 0
            head[i] = 0


@jit
def _push_rows(x: Any, mask: Any, buf: Any, count: Any, head: Any) -> None:
    """Write ``x[i]`` into row ``i``'s ring where ``mask`` is true (overwrites x[k - N - 1])."""
    taps = buf.shape[1]
    for i in range(mask.shape[0]):
        if mask[i]:
            buf[i, head[i]] = x[i]
            head[i] = (head[i] + 1) % taps
            count[i] = min(count[i] + 1, taps)


@jit
def _output_rows(buf: Any, count: Any, out: Any) -> None:
    """Eq. (6) per row: the ring's sum over the samples it holds (NaN before any)."""
    for i in range(out.shape[0]):
        if count[i] <= 0:
            out[i] = math.nan
            continue
        # Slots not yet written hold 0, so the sum is over what has arrived.
        total = 0.0
        for k in range(buf.shape[1]):
            total += buf[i, k]
        out[i] = total / float(count[i])  # y = (1 / min(k + 1, N + 1)) sum x


@dataclass
class FirBank:
    """One eq. (6) filter per vehicle, as ring buffers (structure of arrays).

    Attributes
    ----------
    buffer
        Last ``order + 1`` inputs per vehicle, shape ``(n, order + 1)`` [dBm].
    count
        Samples received since the last reset, shape ``(n,)`` (saturates at
        the number of taps).
    head
        Next write position in the ring, shape ``(n,)``.
    """

    buffer: FloatArray
    count: npt.NDArray[np.int64]
    head: npt.NDArray[np.int64]

    @classmethod
    def empty(cls, n: int, order: int = paper.FIR_ORDER) -> FirBank:
        """Allocate a bank of ``n`` filters of order ``order`` (all empty)."""
        _check_order(order)
        return cls(
            buffer=np.zeros((n, order + 1), dtype=np.float64),
            count=np.zeros(n, dtype=np.int64),
            head=np.zeros(n, dtype=np.int64),
        )

    @property
    def taps(self) -> int:
        """Number of taps, :math:`N + 1`."""
        return int(self.buffer.shape[1])

    def reset(self, mask: BoolArray) -> None:
        """Forget the history of the vehicles where ``mask`` (shape ``(n,)``) is true."""
        _reset_rows(np.asarray(mask, dtype=np.bool_), self.buffer, self.count, self.head)

    def push(self, x: FloatArray, mask: BoolArray) -> FloatArray:
        """Feed ``x`` to the filters where ``mask`` is true; return all outputs.

        Parameters
        ----------
        x
            New input per vehicle, shape ``(n,)`` [dBm]; ignored where ``mask`` is false.
        mask
            Which vehicles received a sample, shape ``(n,)``.

        Returns
        -------
        numpy.ndarray
            Current filter output per vehicle, shape ``(n,)`` [dBm]; NaN for a
            vehicle that has received no sample since its last reset.
        """
        _push_rows(
            np.asarray(x, dtype=np.float64),
            np.asarray(mask, dtype=np.bool_),
            self.buffer,
            self.count,
            self.head,
        )
        return self.output()

    def output(self) -> FloatArray:
        """Current output per vehicle, shape ``(n,)`` [dBm] (NaN before any sample)."""
        out = np.empty(self.count.shape[0])
        _output_rows(self.buffer, self.count, out)
        return out
