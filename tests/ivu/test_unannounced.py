"""A marker heard without its beacon: the zone its own frames name (fixes._unannounced).

Scripted drives with no beacon frame at all (the RSU's beacon never reaches
the vehicle, as on held-out run 5's sites 34 and 47), only the passes of a
marker group: the lead :data:`~rfbump.protocol.frame.MARKER_LEAD_M` before the
marker, whose frames say the zone starts 175 m past it. The car follows the
limit as a limiter would (no faster than the tyres allow), otherwise at
90 km/h, and a pass reaches the controller a few metres after the marker, as
the detector confirms it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from ivu_support import params

from rfbump import paper
from rfbump.ivu import fixes, slots
from rfbump.ivu.controller import Frames, IvuMode, IvuParams, TickInputs, init_state, step
from rfbump.protocol.frame import MARKER_LEAD_M
from rfbump.units import kmh_to_mps

RSU = 9
DIST = 175.0  # the marker's frames: the zone starts this far past it [m]
MARKER_X = 300.0
ZONE_X = MARKER_X + DIST
CONFIRM_M = 6.0  # the pass is reported this far past the transmitter
V0 = kmh_to_mps(90.0)
FALLBACK = kmh_to_mps(paper.FALLBACK_ZONE_SPEED_KMH)
RELEASE = IvuParams().release_limit_mps


@dataclass
class Drive:
    x: np.ndarray
    v: np.ndarray
    limit: np.ndarray
    mode: np.ndarray
    rsu: np.ndarray
    fallback: np.ndarray


def _drive(
    p: IvuParams | None = None,
    *,
    served: bool = True,
    speed_kmh: float = 7.0,
    length_m: float = 17.0,
    beacon_from_x: float = math.inf,
    stop_x: float = 700.0,
) -> Drive:
    """One car, starting at 0. ``served``: it passes the lead first (else the marker first).

    ``beacon_from_x``: from there on it hears the RSU's beacon, at -70 dBm, announcing
    the marker and a zone of 8 km/h over 25 m (80 m past the pole).
    """
    p = p or params()
    st = init_state(1, p)
    st.no_pole_before(0.0)
    # (where the vehicle passes each transmitter, the distance its frames say)
    if served:
        passes = [(MARKER_X - MARKER_LEAD_M, DIST + MARKER_LEAD_M), (MARKER_X, DIST)]
    else:
        passes = [(MARKER_X, DIST), (MARKER_X + MARKER_LEAD_M, DIST + MARKER_LEAD_M)]
    x, v, dt = 0.0, V0, 0.1
    rows: dict[str, list[float]] = {k: [] for k in ("x", "v", "limit", "mode", "rsu", "fb")}
    limit = RELEASE
    for k in range(3000):
        t = k * dt
        v = max(min(V0, v + 2.0 * dt, max(limit, v - 7.0 * dt)), 0.0)
        x += v * dt
        marker: dict[str, float] = {"marker_rsu_id": -1}
        if passes and x >= passes[0][0] + CONFIRM_M:
            at, dist = passes.pop(0)
            marker = {
                "marker_rsu_id": RSU,
                "marker_odometer_m": at,
                "marker_lead": dist > DIST,
                "marker_distance_m": dist,
                "marker_zone_speed_kmh": speed_kmh,
                "marker_zone_length_m": length_m,
            }
        frames = Frames.empty()
        if x >= beacon_from_x:
            frames = Frames.make(
                [0], rsu_id=RSU, rssi_dbm=-70.0, zone_speed_kmh=8.0, zone_length_m=25.0,
                zone_offset_m=80.0, marker_offset_m=DIST,
            )  # fmt: skip
        inputs = TickInputs.make(
            1, time_s=t, speed_mps=v, odometer_m=x, frames=frames, **marker
        )  # fmt: skip
        st, cmd = step(st, inputs, p)
        limit = float(cmd.limit_mps[0])
        for key, value in (("x", x), ("v", v), ("limit", limit), ("mode", cmd.state[0]),
                           ("rsu", cmd.rsu_id[0]), ("fb", cmd.fallback[0])):  # fmt: skip
            rows[key].append(float(value))
        if x >= stop_x:
            break
    a = {k: np.array(r) for k, r in rows.items()}
    return Drive(a["x"], a["v"], a["limit"], a["mode"], a["rsu"], a["fb"] > 0)


def _fastest_in(d: Drive, lo: float, hi: float) -> float:
    return float(d.v[(d.x >= lo) & (d.x <= hi)].max())


def test_the_served_carriageway_meets_the_zone_the_marker_names_at_the_fallback_speed() -> None:
    d = _drive()
    # The zone speed the marker says (7 km/h) is above the fallback's: the fallback's holds.
    assert _fastest_in(d, ZONE_X, ZONE_X + 20.0) <= FALLBACK + 1e-9
    held = d.x[(d.limit <= FALLBACK + 1e-9)]
    assert held.min() >= ZONE_X - 15.0  # the zone speed first held where a driver would
    assert held.max() >= ZONE_X + 20.0  # and over the fallback's 20 m (the marker said 17)
    released = d.x[(d.x > ZONE_X) & (d.limit == RELEASE)]
    assert released.size
    assert released.min() <= ZONE_X + 20.0 + 15.0  # and not held far past it
    bound = d.mode == IvuMode.BRAKING
    assert bound.any()
    assert (d.rsu[bound] == RSU).all()  # its RSU, not the slot's key
    assert d.fallback[bound].all()  # the zone is a failsafe's


def test_a_longer_zone_than_the_fallbacks_is_held_over_its_length() -> None:
    d = _drive(length_m=30.0)
    assert _fastest_in(d, ZONE_X, ZONE_X + 30.0) <= FALLBACK + 1e-9


def test_an_unsigned_frame_cannot_ask_for_less_than_the_fallback() -> None:
    # A forged (or corrupt) frame asking for 12 km/h over 1 m: the fallback's 6 over 20.
    d = _drive(speed_kmh=12.0, length_m=1.0)
    assert _fastest_in(d, ZONE_X, ZONE_X + 20.0) <= FALLBACK + 1e-9


def test_an_unsigned_frame_cannot_hold_traffic_for_kilometres() -> None:
    # A forged frame asking for a 5 km zone: held over 50 m at the most.
    d = _drive(length_m=5000.0, stop_x=ZONE_X + 200.0)
    past = d.x > ZONE_X + fixes.UNANNOUNCED_LENGTH_MAX_M + 15.0
    assert past.any()
    assert (d.limit[past] == RELEASE).all()
    assert _fastest_in(d, ZONE_X, ZONE_X + fixes.UNANNOUNCED_LENGTH_MAX_M) <= FALLBACK + 1e-9


def test_the_other_carriageway_is_released_at_the_groups_second_pass() -> None:
    # It passes the marker first: until the lead, 25 m later, the zone may be ahead
    # (the two carriageways are even); the lead's pass then rules it out.
    d = _drive(served=False, stop_x=600.0)
    second = MARKER_X + MARKER_LEAD_M + CONFIRM_M
    assert (d.limit[d.x >= second + 1.0] == RELEASE).all()
    assert d.v.min() > kmh_to_mps(80.0)  # slowed at most mildly, between the two


def test_without_the_fallback_a_marker_without_its_beacon_is_not_acted_on() -> None:
    d = _drive(params(fallback_enabled=False))
    assert (d.limit == RELEASE).all()


def test_the_beacon_heard_later_takes_over_with_the_fix() -> None:
    # Heard from 40 m past the marker: the RSU's own slot opens with the latest pass
    # and the carriageway the passes gave; the unannounced slot is freed, and the zone
    # is the beacon's (8 km/h over 25 m), where the marker's fix put it.
    p = params()
    d = _drive(p, beacon_from_x=MARKER_X + 40.0)
    assert _fastest_in(d, ZONE_X, ZONE_X + 25.0) <= kmh_to_mps(8.0) + 1e-9
    # Not the fallback's 6 km/h: the unannounced slot no longer binds.
    assert d.v[(d.x >= ZONE_X - 5.0) & (d.x <= ZONE_X + 20.0)].max() > FALLBACK + 0.1


@pytest.mark.parametrize("served", [True, False])
def test_a_pass_with_no_distance_is_not_a_zone(served: bool) -> None:
    # A marker input without what its frames said (an older caller): nothing to place.
    p = params()
    st = init_state(1, p)
    inputs = TickInputs.make(
        1, time_s=0.0, speed_mps=V0, odometer_m=MARKER_X + 6.0, marker_rsu_id=RSU,
        marker_odometer_m=MARKER_X, marker_lead=served,
    )  # fmt: skip
    st, cmd = step(st, inputs, p)
    assert cmd.limit_mps[0] == RELEASE
    assert (st.SI[0, :, slots.SI_ID] == -1).all()
