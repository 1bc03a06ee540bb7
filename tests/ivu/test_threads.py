"""Two controllers stepped at once from two threads give what each gives alone.

The compiled tick releases the GIL, so a Dask worker with several threads (or
any threaded caller) runs two ticks truly at the same time: nothing the tick
writes may be shared between calls.
"""

from __future__ import annotations

import threading

import numpy as np

from rfbump.ivu import sitetable
from rfbump.ivu.controller import Frames, IvuParams, TickInputs, init_state, step

POLE_M = 1500.0
DT_S = 0.1


def _drive(seed: int, n: int = 200, ticks: int = 300) -> np.ndarray:
    """Every tick's limits for ``n`` vehicles driving at an RSU, its frames drawn from ``seed``."""
    tab, _ = sitetable.generic_model()
    u, mean = sitetable.u_grid(), tab[0, sitetable.T_MEAN]
    p = IvuParams()
    st = init_state(n, p)
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.0, POLE_M, n)
    st.no_pole_before(x.copy())
    v = np.full(n, 100 / 3.6)
    out = np.empty((ticks, n))
    for k in range(ticks):
        r = np.interp(x - POLE_M, u, mean) + 6.0 * rng.standard_normal(n)
        heard = np.flatnonzero((r > -93.0) & (rng.random(n) > 0.1))
        fr = Frames.make(heard, rsu_id=1, rssi_dbm=r[heard])
        inp = TickInputs.make(n, time_s=k * DT_S, speed_mps=v, odometer_m=x.copy(), frames=fr)
        st, c = step(st, inp, p)
        out[k] = c.limit_mps
        v = np.clip(np.minimum(c.limit_mps, 100 / 3.6), v - 7.0 * DT_S, v + 2.0 * DT_S)
        x = x + v * DT_S
    return out


def test_two_threads_stepping_at_once_give_the_results_of_each_alone() -> None:
    alone = {seed: _drive(seed) for seed in (1, 2)}
    assert not np.array_equal(alone[1], alone[2])  # two different drives
    got: dict[int, np.ndarray] = {}
    for _ in range(3):
        threads = [
            threading.Thread(target=lambda s=seed: got.__setitem__(s, _drive(s))) for seed in (1, 2)
        ]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
        for seed in (1, 2):
            np.testing.assert_array_equal(got[seed], alone[seed], err_msg=f"drive {seed}")
