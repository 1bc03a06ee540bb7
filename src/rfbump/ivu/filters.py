"""The paper's RSSI smoothing filter, eq. (6): a causal moving-average FIR.

.. math::

    y[k] = \\frac{1}{N + 1} \\sum_{i=0}^{N} x[k - i]

with order :math:`N` (the paper uses :math:`N = 2`, three taps). Until
:math:`N + 1` samples have arrived the output averages the samples seen so far,
so the first output equals the first input.

Two forms share the same arithmetic:

- :func:`moving_average` filters whole sequences (replay, plots);
- :class:`FirBank` keeps one ring buffer per vehicle and advances the vehicles
  that received a sample this tick, in O(N) per vehicle and without a Python
  loop over vehicles (the controller's form).

Source: Agbolade, "Radio Frequency Speed Bumps ...", eq. (6).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from rfbump.errors import ParameterError
from rfbump.ivu import legacy_kernel as kernel

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


def _check_order(order: int) -> None:
    if not isinstance(order, int) or isinstance(order, bool) or order < 0 or order > 64:
        raise ParameterError("fir_order", order, "an integer in [0, 64]")


def moving_average(x: npt.ArrayLike, order: int = 2) -> FloatArray:
    """Filter a sequence with the causal moving average of eq. (6).

    Parameters
    ----------
    x
        Samples along the last axis, shape ``(..., k)`` [any unit, e.g. dBm].
    order
        Filter order :math:`N` (taps = N + 1).

    Returns
    -------
    numpy.ndarray
        Shape of ``x``; ``y[..., k]`` is the mean of ``x[..., max(0, k-N):k+1]``.
    """
    _check_order(order)
    arr = np.asarray(x, dtype=np.float64)
    k = arr.shape[-1]
    if k == 0:
        return arr.copy()
    csum = np.cumsum(arr, axis=-1)
    out = csum.copy()
    taps = order + 1
    if k > taps:
        out[..., taps:] = csum[..., taps:] - csum[..., :-taps]
    counts = np.minimum(np.arange(1, k + 1), taps).astype(np.float64)
    return np.asarray(out / counts, dtype=np.float64)


@dataclass
class FirBank:
    """One eq. (6) filter per vehicle, as ring buffers.

    Attributes
    ----------
    buffer
        Last ``order + 1`` inputs per vehicle, shape ``(n, order + 1)``.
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
    def empty(cls, n: int, order: int = 2) -> FirBank:
        """Allocate a bank of ``n`` filters of order ``order``."""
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
        """Forget the history of the vehicles where ``mask`` is true."""
        kernel.fir_reset_rows(np.asarray(mask, dtype=np.bool_), self.buffer, self.count, self.head)

    def push(self, x: FloatArray, mask: BoolArray) -> FloatArray:
        """Feed ``x`` to the filters where ``mask`` is true; return all outputs.

        Parameters
        ----------
        x
            New input per vehicle, shape ``(n,)``; ignored where ``mask`` is false.
        mask
            Which vehicles received a sample, shape ``(n,)``.

        Returns
        -------
        numpy.ndarray
            Current filter output per vehicle, shape ``(n,)``; NaN for a vehicle
            that has received no sample since its last reset.
        """
        kernel.fir_push_rows(
            np.asarray(x, dtype=np.float64),
            np.asarray(mask, dtype=np.bool_),
            self.buffer,
            self.count,
            self.head,
        )
        return self.output()

    def output(self) -> FloatArray:
        """Current output per vehicle, shape ``(n,)`` (NaN before any sample).

        Slots not yet written hold zero, so the sum over the ring divided by
        the number of samples seen is the eq. (6) mean over what has arrived.
        """
        out = np.empty(self.count.shape[0])
        kernel.fir_output_rows(self.buffer, self.count, out)
        return out
