"""GNSS with the radio: an outage, and a spoofer (the GNSS filter and the kernel's fusion).

Drives past the synthetic site of :mod:`ivu_support`, the zone 80 m past the
pole at 1000 m; a fix every tick with 1.5 m of white error, or a spoofed one.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from ivu_support import drive, params

from rfbump.ivu import belief as bf
from rfbump.ivu import slots
from rfbump.ivu.controller import IvuMode
from rfbump.units import kmh_to_mps

N = 60
BOUND = kmh_to_mps(11.0)
LONG = {"duration_s": 240.0, "stop_at_m": 1250.0}  # the bump's 12 km/h less the limiter's overshoot


def _limit_in_zone(d) -> np.ndarray:
    inside = (d.x_m >= d.zone_start_m) & (d.x_m <= d.zone_end_m)
    return np.where(inside, d.limit_mps, 0.0).max(axis=0)


def test_an_outage_before_the_filter_settles_leaves_the_radio_belief() -> None:
    # GNSS for the first 6 s (to 167 m), less than the 8 s (gnss_fault_s) its filter
    # takes to settle, then none. A filter that never settled is the grid's to fuse
    # with, never to change: for the vehicles that heard the RSU meanwhile, the
    # commands are exactly those of the same drive that knew only its heading.
    outage = drive(n=N, seed=11, gnss="fix", gnss_until_s=6.0, gnss_seed=99)
    heading = drive(n=N, seed=11, gnss="heading")
    heard = (outage.state[:60] == int(IvuMode.RANGING)).any(axis=0)
    assert heard.mean() > 0.7
    assert outage.limit_mps.shape == heading.limit_mps.shape
    np.testing.assert_array_equal(outage.limit_mps[:, heard], heading.limit_mps[:, heard])
    np.testing.assert_array_equal(outage.zone_lo_m[:, heard], heading.zone_lo_m[:, heard])
    assert (_limit_in_zone(outage) <= BOUND + 1e-9).all()


def test_a_settled_filter_carries_the_zone_through_an_outage() -> None:
    # A receiver 8 dB weaker than the survey's misleads the radio's belief: with GNSS
    # lost 250 m before the zone and the radio alone from there, 14 of these 40 drives
    # crossed the zone above 12 km/h. A filter that had settled keeps its zone start
    # on the odometer (the odometer's scale error is one of its states): none of the
    # vehicles whose filter had settled does.
    n, until = 40, 30.0
    settled = np.zeros(n, dtype=bool)

    def probe(k: int, st: Any, c: Any) -> None:
        if k == round(until / 0.1) - 1:  # the last tick with GNSS
            for i in range(n):
                mine = st.SI[i, :, slots.SI_ID] >= 0
                settled[i] = bool((st.GF[i, mine, bf.GF_SETTLED] > 0).any())

    d = drive(
        n=n, seed=13, gnss="fix", gnss_until_s=until, gnss_seed=98, receiver_offset_db=-8.0,
        probe=probe,
    )  # fmt: skip
    assert settled.sum() >= 10
    fast = d.max_speed_in(d.zone_start_m, d.zone_end_m) > kmh_to_mps(12.0)
    assert not (fast & settled).any()


@pytest.mark.parametrize("marker", [np.nan, 200.0])
def test_an_outage_while_braking_keeps_the_odometry_carried_belief(marker: float) -> None:
    # GNSS fused up to 150 m before the zone (t = 33 s at 100 km/h, braking begun),
    # then lost: odometry carries the radio's (and marker's) belief the rest of the way.
    d = drive(n=N, seed=12, gnss="fix", gnss_until_s=33.0, marker_before_zone_m=marker)
    k0 = 330
    braking = d.limit_mps[k0] < params().release_limit_mps
    assert braking.mean() > 0.5  # the outage came while most were braking
    assert (_limit_in_zone(d) <= BOUND + 1e-9).all()
    assert (d.max_speed_in(d.zone_start_m, d.zone_end_m) <= kmh_to_mps(12.0)).all()
    # Nobody released before the zone's end.
    assert (d.first_release_x_past(d.zone_start_m, BOUND) >= d.zone_end_m).all()


@pytest.mark.parametrize(
    "offset_m",
    [
        100.0,
        pytest.param(
            -100.0,
            marks=pytest.mark.xfail(
                strict=True,
                reason="known limit: a fix spoofed 100 m back agrees with the radio's belief "
                "while it is wide; the fault is latched once the radio rules it out at the "
                "envelope's risk, which for 3 of these 60 drives comes only at the zone "
                "(19 of 60 before the latch)",
            ),
        ),
    ],
)
def test_a_spoofed_fix_raises_the_alarm_and_does_not_release_in_the_zone(offset_m: float) -> None:
    # Every fix offset by 100 m along the road from the first one on (a spoofer that
    # took the receiver before the site): consistent with itself, so the filter settles.
    # (The IVU takes the nearer start and the later end of the two: a vehicle may crawl
    # from 100 m before the zone, or be held 100 m past it; the drive runs long enough.)
    d = drive(n=N, seed=13, gnss="fix", gnss_offset_m=offset_m, **LONG)
    before_end = d.x_m <= d.zone_end_m
    assert (d.alarm & before_end).any(axis=0).all()  # every vehicle saw the alarm
    assert (_limit_in_zone(d) <= BOUND + 1e-9).all()
    assert (d.first_release_x_past(d.zone_start_m, BOUND) >= d.zone_end_m).all()


@pytest.mark.parametrize("offset_m", [100.0, -100.0])
def test_with_a_marker_a_spoofed_fix_raises_the_alarm_and_the_zone_holds(offset_m: float) -> None:
    d = drive(n=N, seed=14, gnss="fix", gnss_offset_m=offset_m, marker_before_zone_m=200.0, **LONG)
    before_end = d.x_m <= d.zone_end_m
    assert (d.alarm & before_end).any(axis=0).all()
    assert (_limit_in_zone(d) <= BOUND + 1e-9).all()
    assert (d.first_release_x_past(d.zone_start_m, BOUND) >= d.zone_end_m).all()


def test_honest_fixes_brake_for_the_zone_and_release_past_it() -> None:
    d = drive(n=N, seed=15, gnss="fix", marker_before_zone_m=200.0)
    assert (_limit_in_zone(d) <= BOUND + 1e-9).all()
    assert (d.max_speed_in(d.zone_start_m + 5.0, d.zone_end_m) <= kmh_to_mps(6.0) + 1e-9).all()
    assert (d.first_release_x_past(d.zone_start_m, BOUND) >= d.zone_end_m).all()
