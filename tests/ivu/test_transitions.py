"""Every state and transition of the operation protocol, one scripted scene each."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from rfbump import paper
from rfbump.ivu.controller import IvuMode, IvuParams, TickInputs, init_state, step, transitions
from rfbump.radio.link_budget import rx_power_dbm

M = IvuMode
RELEASE = paper.MAX_SPEED_KMH / 3.6


def scene(
    p: IvuParams,
    *,
    seconds: float,
    speed: Callable[[float], float] | float = 20.0,
    rsu_m: float = 400.0,
    heard: Callable[[float, float], bool] | None = None,
    dt: float = 0.1,
    **fields: Callable[[float], Any] | Any,
) -> tuple[set[tuple[IvuMode, IvuMode]], set[IvuMode], list[float]]:
    """Drive one vehicle; return the (from, to) edges, the modes entered, the limits.

    ``fields`` are TickInputs fields, constants or functions of time.
    """
    st = init_state(1, p)
    x = 0.0
    edges: set[tuple[IvuMode, IvuMode]] = set()
    entered: set[IvuMode] = set()
    limits: list[float] = []
    for k in range(int(seconds / dt)):
        t = k * dt
        v = speed(t) if callable(speed) else speed
        ok = heard(t, x) if heard is not None else True
        r = float(rx_power_dbm(float(np.hypot(rsu_m - x, 5.0))))
        kw = {name: (f(t) if callable(f) else f) for name, f in fields.items()}
        inp = TickInputs.make(
            1,
            time_s=t,
            speed_mps=v,
            odometer_m=x,
            frame_received=ok,
            rssi_dbm=r if ok else np.nan,
            **kw,
        )
        st, c = step(st, inp, p)
        for tr in transitions(c):
            chain = [tr.from_mode, *tr.via, tr.to_mode]
            entered.update(chain[1:])
            edges.add((tr.from_mode, tr.to_mode))
            if not tr.via:
                edges.add((tr.from_mode, tr.to_mode))
        limits.append(float(c.limit_mps[0]))
        x += v * dt
    return edges, entered, limits


def test_decoding_retries_until_a_payload_then_acquires() -> None:
    edges, _entered, _ = scene(IvuParams(), seconds=6.0, decoded=lambda t: t > 3.0)
    assert (M.LISTENING, M.DECODING) in edges
    assert (M.DECODING, M.ACQUIRING) in edges


def test_a_track_lost_while_decoding_goes_back_to_listening() -> None:
    p = IvuParams(fallback_enabled=False)
    edges, _, _ = scene(p, seconds=12.0, decoded=False, heard=lambda t, x: t < 2.0)
    assert (M.DECODING, M.LISTENING) in edges


def test_acquiring_ranging_armed_braking_at_moderate_speed() -> None:
    # 60 km/h, first heard 600 m out: the fit settles before the braking point.
    # (One stage: with two, the first stage may start in the very tick of arming.)
    p = IvuParams(two_stage=False)
    edges, entered, _ = scene(p, seconds=60.0, speed=60 / 3.6, rsu_m=600.0)
    assert {M.ACQUIRING, M.RANGING, M.ARMED, M.BRAKING, M.ZONE, M.RELEASING} <= entered
    assert (M.ARMED, M.BRAKING) in edges


def test_paper_mode_waits_for_the_whole_acquisition_window() -> None:
    p = IvuParams(estimator="threshold")
    st = init_state(1, p)
    decided_at = None
    for k in range(150):
        t = k * 0.1
        x = 20.0 * t
        r = float(rx_power_dbm(float(np.hypot(1000.0 - x, 5.0))))
        inp = TickInputs.make(
            1, time_s=t, speed_mps=20.0, odometer_m=x, frame_received=True, rssi_dbm=r
        )
        st, c = step(st, inp, p)
        if decided_at is None and c.state[0] == M.RANGING:
            decided_at = t
    assert decided_at == pytest.approx(paper.RSSI_ACQUISITION_S, abs=0.11)


def test_departing_then_out_of_range_then_listening() -> None:
    # Starts past the zone driving away; frames stop 400 m on.
    p = IvuParams()
    edges, entered, limits = scene(p, seconds=40.0, rsu_m=-150.0, heard=lambda t, x: x < 400.0)
    assert M.DEPARTING in entered
    assert (M.DEPARTING, M.LISTENING) in edges
    assert min(limits) == pytest.approx(RELEASE)


def test_other_carriageway_is_ignored_until_out_of_range() -> None:
    edges, entered, limits = scene(
        IvuParams(), seconds=40.0, served_direction=False, heard=lambda t, x: x < 300.0
    )
    assert M.IGNORING in entered
    assert (M.IGNORING, M.LISTENING) in edges
    assert min(limits) == pytest.approx(RELEASE)


def test_a_beacon_turning_unserved_while_braking_releases() -> None:
    # The carriageway flag flips (e.g. a U-turn detected by the caller) mid-braking.
    edges, entered, limits = scene(
        IvuParams(), seconds=60.0, speed=60 / 3.6, served_direction=lambda t: t < 26.0
    )
    assert M.BRAKING in entered
    assert (M.BRAKING, M.RELEASING) in edges
    assert limits[-1] == pytest.approx(RELEASE)


def test_released_then_listening_after_the_rsu_is_out_of_range() -> None:
    edges, entered, limits = scene(
        IvuParams(), seconds=90.0, speed=60 / 3.6, heard=lambda t, x: x < 560.0
    )
    assert {M.ZONE, M.RELEASING, M.RELEASED} <= entered
    assert (M.RELEASED, M.LISTENING) in edges
    assert limits[-1] == pytest.approx(RELEASE)


def test_a_new_rsu_is_tracked_once_the_old_one_is_ignored() -> None:
    # Other carriageway for RSU 1; then RSU 2 (served) takes over.
    edges, entered, _ = scene(
        IvuParams(),
        seconds=30.0,
        rsu_id=lambda t: 1 if t < 10.0 else 2,
        served_direction=lambda t: t >= 10.0,
    )
    assert (M.IGNORING, M.ACQUIRING) in edges or M.BRAKING in entered


def test_exempt_class_leaves_exempt_state_when_flag_drops() -> None:
    edges, _, limits = scene(IvuParams(), seconds=3.0, exempt=lambda t: t < 1.0)
    assert (M.EXEMPT, M.ACQUIRING) in edges or (M.EXEMPT, M.LISTENING) in edges
    assert limits[0] == pytest.approx(RELEASE)


def test_payload_zone_speed_is_clamped_to_the_paper_ceiling() -> None:
    # A payload asking for 40 km/h is held to 12 km/h (the paper's maximum).
    p = IvuParams()
    _, entered, limits = scene(p, seconds=60.0, speed=60 / 3.6, zone_speed_kmh=40.0)
    assert M.ZONE in entered
    assert min(limits) == pytest.approx(paper.BUMP_SPEED_MAX_KMH / 3.6)
