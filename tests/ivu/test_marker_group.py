"""A marker group: two markers whose order of passing gives the direction of travel.

The kernel's marker update (:func:`rfbump.ivu.fixes._marker`) on one slot
whose belief from RSSI is prepared by hand: the slot's zone starts 80 m past
its pole, its marker stands 200 m before the zone (120 m before the pole),
and the group's lead :data:`~rfbump.protocol.frame.MARKER_LEAD_M` further out.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rfbump.ivu import belief as bf
from rfbump.ivu import fixes, slots
from rfbump.ivu.controller import IvuParams
from rfbump.protocol.frame import MARKER_LEAD_M

C = bf.CELLS
OFF, MARK, SIGMA = 80.0, 200.0, 1.0
C_MARKER = OFF - MARK  # the marker from the pole along the served direction: -120 m
C_LEAD = C_MARKER - MARKER_LEAD_M


def _slot(w0: float, h0: tuple[float, float], h1: tuple[float, float]) -> tuple[np.ndarray, ...]:
    """One vehicle, one slot: the served carriageway at weight ``w0``, each belief uniform."""
    SF = np.full((1, slots.SLOTS, slots.SF_ROWS), np.nan)
    SI = np.zeros((1, slots.SLOTS, slots.SI_ROWS), dtype=np.int64)
    HF = np.zeros((1, slots.SLOTS, 2, bf.HF_ROWS))
    GP = np.zeros((1, slots.SLOTS, 2, C))
    GM = np.zeros((1, slots.SLOTS, 2, 2 * C))
    SI[0, :, slots.SI_ID] = -1
    SI[0, 0, slots.SI_ID] = 7
    SF[0, 0, slots.SF_OFF] = OFF
    SF[0, 0, slots.SF_MARK] = MARK
    SF[0, 0, slots.SF_RANGE] = 500.0
    SF[0, 0, slots.SF_CARRY] = OFF
    bf.init_grid(HF, GP, GM, 0, 0, 0, h0[0], h0[1], math.log(w0), 3.0)
    bf.init_grid(HF, GP, GM, 0, 0, 1, h1[0], h1[1], math.log(1.0 - w0), 3.0)
    return SF, SI, HF, GP, GM


def _fix(arrays: tuple[np.ndarray, ...], odo: float, lead: bool) -> None:
    SF, SI, HF, GP, GM = arrays
    fixes._marker(
        SF, SI, HF, GP, GM, np.zeros(3 * C), 0, 0, odo, SIGMA, fixes._mark_of(SF, 0, 0, lead)
    )


def _w0(arrays: tuple[np.ndarray, ...]) -> float:
    return math.exp(arrays[2][0, 0, 0, bf.HF_LOGW])


def test_the_pair_in_the_served_order_outweighs_a_confidently_wrong_rssi_belief() -> None:
    # RSSI puts the pole 200-264 m further than it is (a site that lost power since
    # its survey): the lead's fix alone then says "the other carriageway", as a lone
    # marker's does. The marker's fix 10 m later is where the served carriageway
    # puts it and nowhere near where the other one would (10 m before the lead): 20
    # deviations off, only a gross error of the detector's (1e-5) could explain it.
    pole = 1200.0
    a = _slot(0.3, (1400.0, 1464.0), (900.0, 1600.0))
    _fix(a, pole + C_LEAD, lead=True)
    assert _w0(a) < 1e-2
    _fix(a, pole + C_MARKER, lead=False)
    assert _w0(a) > 0.99
    SF, SI, HF, GP, _GM = a
    assert SI[0, 0, slots.SI_MARKED] == 2
    assert bf.quantile(HF, GP, 0, 0, 0, 0.5) == pytest.approx(pole, abs=0.5)
    # Odometry carries the zone from the marker nearer it.
    assert SF[0, 0, slots.SF_CARRY] == MARK


def test_the_pair_in_the_other_order_rules_the_served_carriageway_out() -> None:
    # RSSI says "served" (0.9) and the marker's fix, the first, agrees with where it
    # put the pole; the lead 10 m after it is where only the other carriageway has it.
    s = 1000.0
    a = _slot(0.9, (s - C_MARKER - 32.0, s - C_MARKER + 32.0), (500.0, 1500.0))
    _fix(a, s, lead=False)
    assert _w0(a) > 0.5
    _fix(a, s + MARKER_LEAD_M, lead=True)
    # Below the envelope's risk: the RSU is set aside (its zone is not this vehicle's).
    assert _w0(a) < IvuParams().eps


def test_a_marker_passed_again_counts_once() -> None:
    pole = 1200.0
    a = _slot(0.5, (1150.0, 1250.0), (900.0, 1600.0))
    _fix(a, pole + C_MARKER, lead=False)
    before = a[3].copy(), _w0(a)
    _fix(a, pole + C_MARKER + 3.0, lead=False)  # the same marker: no new evidence
    np.testing.assert_array_equal(a[3], before[0])
    assert _w0(a) == before[1]
    assert a[1][0, 0, slots.SI_MARKED] == 1
