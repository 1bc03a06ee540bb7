"""A pool of IVU controller rows for vehicles that come and go.

The controller (:mod:`rfbump.ivu.controller`) works on a fixed batch of
``n`` rows. In SUMO vehicles depart and arrive, so the co-simulation keeps
a pool: a departing equipped vehicle takes a free row (freshly reset), an
arriving one frees it, and the pool doubles when full. The controller's state
is a tree of dataclasses of arrays; which axis of each array is the vehicle
axis is found once by comparing ``init_state(1)`` with ``init_state(2)``, so
the pool needs no knowledge of the state's fields (but for :meth:`IvuPool.idle`,
which reads which RSUs a row tracks).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import numpy.typing as npt

from rfbump.ivu import slots as ivu_slots
from rfbump.ivu.controller import IvuMode, IvuParams, IvuState, init_state

#: Modes of a row that, tracking no RSU, a tick with no frame leaves as it is.
IDLE_MODES = (IvuMode.LISTENING, IvuMode.EXEMPT)


def _axes(a: Any, b: Any) -> Any:
    """Mirror of the state tree with, for each array, its vehicle axis (or None)."""
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        return {
            f.name: _axes(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a)
        }
    if isinstance(a, np.ndarray):
        diff = [i for i, (x, y) in enumerate(zip(a.shape, b.shape, strict=True)) if x != y]
        return diff[0] if diff else None
    return None


def _walk(state: Any, fresh: Any, axes: Any, fn: Any) -> None:
    for name, axis in axes.items():
        value = getattr(state, name)
        if isinstance(axis, dict):
            _walk(value, getattr(fresh, name), axis, fn)
        elif axis is not None:
            fn(state, name, value, getattr(fresh, name), axis)


class IvuPool:
    """Controller rows for a changing set of vehicles.

    Parameters
    ----------
    params
        Controller parameters.
    capacity
        Initial number of rows (grows by doubling).
    """

    def __init__(self, params: IvuParams, capacity: int = 64) -> None:
        self.params = params
        self._axes = _axes(init_state(1, params), init_state(2, params))
        self._fresh = init_state(1, params)
        self.state: IvuState = init_state(capacity, params)
        self._idle_modes = np.zeros(max(int(m) for m in IvuMode) + 1, dtype=np.bool_)
        self._idle_modes[[int(m) for m in IDLE_MODES]] = True
        self.row_of: dict[str, int] = {}
        self._free: list[int] = list(range(capacity - 1, -1, -1))
        self.vehicle_of: list[str | None] = [None] * capacity

    @property
    def capacity(self) -> int:
        """Number of rows."""
        return self.state.n

    def _grow(self) -> None:
        old = self.state
        n_old = old.n
        new = init_state(2 * n_old, self.params)

        _copy_rows(old, new, self._axes, n_old)
        self.state = new
        self._free.extend(range(2 * n_old - 1, n_old - 1, -1))
        self.vehicle_of.extend([None] * n_old)

    def _reset(self, row: int) -> None:
        def reset(st: Any, name: str, value: np.ndarray, fresh: np.ndarray, axis: int) -> None:
            index: list[Any] = [slice(None)] * value.ndim
            index[axis] = row
            src: list[Any] = [slice(None)] * fresh.ndim
            src[axis] = 0
            value[tuple(index)] = fresh[tuple(src)]

        _walk(self.state, self._fresh, self._axes, reset)

    def idle(self, mode: npt.NDArray[Any], out: npt.NDArray[np.bool_]) -> npt.NDArray[np.bool_]:
        """Which rows a tick with no frame leaves as they are, into ``out`` (shape ``(capacity,)``).

        A row is idle when it tracks no RSU (no slot held, not even one done
        with) and its mode (``mode``, the codes of the last step's
        ``Commands.state``) is LISTENING or EXEMPT: the controller then keeps
        its limit at the release speed and changes nothing (its odometer
        start must be set, :meth:`rfbump.ivu.controller.IvuState.listening_since`).
        """
        free = (self.state.SI[:, :, ivu_slots.SI_ID] == -1).all(axis=1)
        np.logical_and(free, self._idle_modes[mode], out=out)
        return out

    def add(self, vehicle_id: str) -> int:
        """Give ``vehicle_id`` a fresh row; return it."""
        if not self._free:
            self._grow()
        row = self._free.pop()
        self._reset(row)
        self.row_of[vehicle_id] = row
        self.vehicle_of[row] = vehicle_id
        return row

    def remove(self, vehicle_id: str) -> None:
        """Free the row of ``vehicle_id`` (no-op if it has none).

        The row is reset at once (as it is again when it is next taken): a
        freed row is LISTENING with no input, the cheapest row for the
        controller to step, instead of running on its vehicle's last state
        until its timeouts end the episode. Rows are independent, so this
        changes nothing for the others.
        """
        row = self.row_of.pop(vehicle_id, None)
        if row is not None:
            self._reset(row)
            self.vehicle_of[row] = None
            self._free.append(row)


def _copy_rows(old: Any, new: Any, axes: Any, n_old: int) -> None:
    for name, axis in axes.items():
        if isinstance(axis, dict):
            _copy_rows(getattr(old, name), getattr(new, name), axis, n_old)
        elif axis is not None:
            src = getattr(old, name)
            dst = getattr(new, name)
            index: list[Any] = [slice(None)] * dst.ndim
            index[axis] = slice(0, n_old)
            dst[tuple(index)] = src
