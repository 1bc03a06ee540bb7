"""Frames heard over a short stretch of road make one RSSI observation (kernel._rssi).

One vehicle drives at the synthetic site's RSU (tests/ivu/ivu_support.py) and
hears a frame every tick; the slot's gathered frames (``SF_BIN_N``) and the
odometer of its belief's last RSSI update (``HF_LAST_ODO``) say when frames
were applied, and where.
"""

from __future__ import annotations

import numpy as np
from ivu_support import DECORR_M, RSU_ID, params, profile_dbm

from rfbump.ivu import belief as bf
from rfbump.ivu import kernel
from rfbump.ivu import slots as lay
from rfbump.ivu.controller import Frames, TickInputs, init_state, step

DT_S = 0.1
POLE_M = 600.0


def _drive(speeds: list[float], x0: float = 100.0) -> list[tuple[float, float, float]]:
    """Per tick: (odometer, frames gathered, odometer of the last RSSI update)."""
    p = params()
    st = init_state(1, p)
    st.no_pole_before(0.0)
    rng = np.random.default_rng(3)
    x = x0
    out = []
    for k, v in enumerate(speeds):
        r = float(profile_dbm(x - POLE_M)) + 2.0 * rng.standard_normal()
        fr = Frames.make([0], rsu_id=RSU_ID, rssi_dbm=r)
        inp = TickInputs.make(1, time_s=(k + 1) * DT_S, speed_mps=v, odometer_m=x, frames=fr)
        st, _ = step(st, inp, p)
        slot = int(np.flatnonzero(st.SI[0, :, lay.SI_ID] == RSU_ID)[0])
        out.append((x, st.SF[0, slot, lay.SF_BIN_N], st.HF[0, slot, 0, bf.HF_LAST_ODO]))
        x += v * DT_S
    return out


def test_at_speed_every_frame_updates_the_belief_at_once() -> None:
    for x, gathered, last in _drive([25.0] * 40):
        assert gathered == 0
        assert last == x


def test_crawling_frames_gather_into_one_update_a_span_of_road() -> None:
    span = min(kernel.RSSI_BIN_MAX_M, kernel.RSSI_BIN_DECORR * DECORR_M)
    rows = _drive([1.0] * 300)  # 30 m at 0.1 m a frame
    xs = np.array([r[0] for r in rows])
    lasts = np.array([r[2] for r in rows])
    applied = np.unique(lasts[np.isfinite(lasts)])
    # One update a span of road (the first when the first span is gathered), give
    # or take the frame that tips it over.
    assert 25 <= applied.size <= 32, applied.size
    steps = np.diff(applied)
    assert ((steps > span - 1e-9) & (steps < span + 0.1 + 1e-9)).all(), steps
    # Each update sits at the mean odometer of the frames it gathered: mid-span,
    # about half a span behind the vehicle when it is applied.
    when = np.flatnonzero(np.diff(np.nan_to_num(lasts, nan=-1.0)) != 0) + 1
    lag = xs[when] - lasts[when]
    assert ((lag > span / 2 - 0.1) & (lag < span / 2 + 0.1)).all(), lag
    assert max(r[1] for r in rows) <= round(span / 0.1) + 1


def test_a_stopped_vehicle_gathers_until_it_moves_on() -> None:
    rows = _drive([25.0] + [0.0] * 50 + [25.0] * 2)
    x_stop = rows[1][0]
    stopped = rows[1:51]
    assert [r[1] for r in stopped] == list(range(1, 51))  # gathered, none applied
    assert all(r[2] == rows[0][2] for r in stopped)
    # Moving on, the 50 frames of the stop and the tick's own are one observation there.
    x, gathered, last = rows[51]
    assert x == x_stop
    assert gathered == 0
    assert abs(last - x_stop) < 1e-9
    assert rows[52][2] == rows[52][0]  # and at speed every frame again at once
