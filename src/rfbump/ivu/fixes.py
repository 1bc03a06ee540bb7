"""Marker fixes in the IVU's beliefs: a pass, a pending pass, a marker without its beacon.

A marker's pass (from the pass detector, :mod:`rfbump.ivu.marker`) places its
RSU's zone to within metres (:func:`_marker`); a pass for an RSU without a
slot waits for its beacon (:func:`_pend`, :func:`_reopen`) and meanwhile places
the zone its own frames name (:func:`_unannounced`); a marker that gave no
fix by where it would have is evidence too (:func:`_unseen_span`). Called
from :func:`rfbump.ivu.kernel.step_rows`, on the state of :mod:`rfbump.ivu.slots`.
"""

from __future__ import annotations

import math
from typing import Any

from rfbump.ivu import belief as bf
from rfbump.ivu import marker as mk
from rfbump.ivu import sitetable as st
from rfbump.ivu.slots import (
    IG_ID,
    IG_UNTIL,
    IG_W,
    IGNORED,
    P_FB_LENGTH,
    P_FB_SPEED,
    P_MK_MISS,
    P_MK_SIGMA,
    SF_CARRY,
    SF_FIXED,
    SF_HEARD_S,
    SF_HEARD_T,
    SF_MARK,
    SF_OFF,
    SF_RADIO_LLR,
    SF_RANGE,
    SF_UNSEEN,
    SF_ZEND,
    SF_ZLO,
    SI_BEARING,
    SI_DIRTY,
    SI_GEO,
    SI_MARKED,
    UNANNOUNCED_ID,
    VF_PEND_ID,
    VF_PEND_LEAD,
    VF_PEND_ODO,
    VF_PEND_SIG,
    VF_PEND_W,
    _claim,
    _free_slot,
    _ignored,
    _reweigh,
    _slot_of,
)
from rfbump.jit import jit_inline, jit_leaf
from rfbump.protocol.frame import MARKER_LEAD_M

#: The longest zone a marker's unsigned frame can ask for without its beacon [m]: a
#: zone stands where a bump would, tens of metres (the drawn sites' 15-30 m, the
#: paper's 20 m); without a bound a forged frame could hold traffic at walking
#: speed for kilometres.
UNANNOUNCED_LENGTH_MAX_M = 50.0


@jit_inline
def _unseen_span(
    SF: Any, SI: Any, HF: Any, P: Any, i: int, k: int, s: float
) -> tuple[float, float]:
    """Poles ``(lo, hi]`` that would have given a marker fix by odometer ``s``, yet gave none.

    The pass is confirmed :data:`rfbump.ivu.marker.CONFIRM_M` past the
    marker (after the smoother's lag, and the fix's error): a pole ``p``
    would have given a fix by ``s`` if ``s - reach > p + c``, since the slot
    opened (``SF_UNSEEN``; before it, a pass goes to :func:`_pend`). Empty
    once the slot has its fix, or where its RSU has no marker.
    """
    mark = SF[i, k, SF_MARK]
    if P[P_MK_MISS] <= 0.0 or math.isnan(mark) or SI[i, k, SI_MARKED] > 0:
        return 0.0, 0.0
    if HF[i, k, 0, bf.HF_ALIVE] <= 0:
        return 0.0, 0.0
    reach = mk.CONFIRM_M + mk.SMOOTH_M + 10.0 * P[P_MK_SIGMA] + 2.0
    c = SF[i, k, SF_OFF] - mark
    return SF[i, k, SF_UNSEEN] - reach - c, s - reach - c


@jit_leaf
def _pend(VF: Any, SI: Any, IG: Any, i: int, rid: int, fix_s: float, sigma: float,
          lead: bool, s: float) -> None:  # fmt: skip
    """A marker's fix for RSU ``rid``, which has no slot: kept until its beacon is heard.

    Its RSU may have been set aside (passed, or the other carriageway's) on
    RSSI alone, or not heard yet; the fix is new evidence, so the RSU's frames
    are no longer ignored and the next one opens its slot with the fix
    (:func:`_reopen`).
    """
    if _slot_of(SI, i, rid) >= 0:
        return
    VF[i, VF_PEND_ID] = rid
    VF[i, VF_PEND_ODO] = fix_s
    VF[i, VF_PEND_SIG] = sigma
    VF[i, VF_PEND_LEAD] = 1.0 if lead else 0.0
    VF[i, VF_PEND_W] = math.nan
    for q in range(IGNORED):
        if IG[i, q, IG_ID] == rid and s < IG[i, q, IG_UNTIL]:
            VF[i, VF_PEND_W] = IG[i, q, IG_W]
            IG[i, q, IG_UNTIL] = -math.inf


@jit_leaf
def _reopen(SF: Any, SI: Any, HF: Any, GP: Any, GM: Any, VF: Any, tmp: Any, i: int,
            k: int) -> None:  # fmt: skip
    """Slot ``k`` just opened for the RSU of a pending fix: the fix, and the weight it had.

    The served carriageway's weight is what it was when the RSU was set
    aside, doubted as at any fix (:func:`rfbump.ivu.belief.doubt`); even if it was never
    tracked.
    """
    w = VF[i, VF_PEND_W]
    if not math.isnan(w) and HF[i, k, 0, bf.HF_ALIVE] > 0 and HF[i, k, 1, bf.HF_ALIVE] > 0:
        w = min(max(w, 0.0), 1.0)
        HF[i, k, 0, bf.HF_LOGW] = math.log(w) if w > 0.0 else -745.0
        HF[i, k, 1, bf.HF_LOGW] = math.log(1.0 - w) if w < 1.0 else -745.0
    mark = _mark_of(SF, i, k, VF[i, VF_PEND_LEAD] > 0.0)
    _marker(SF, SI, HF, GP, GM, tmp, i, k, VF[i, VF_PEND_ODO], VF[i, VF_PEND_SIG], mark)
    VF[i, VF_PEND_ID] = math.nan


@jit_inline
def _mark_of(SF: Any, i: int, k: int, lead: bool) -> float:
    """How far before slot ``k``'s zone start its marker stands, or its group's lead [m]."""
    return float(SF[i, k, SF_MARK] + (MARKER_LEAD_M if lead else 0.0))


@jit_leaf
def _unannounced(
    SF: Any, SI: Any, HF: Any, GP: Any, GM: Any, GF: Any, IG: Any, tmp: Any, P: Any, i: int,
    rid: int, fix_s: float, sigma: float, dist: float, vz: float, length: float, s: float,
    t: float, row: int,
) -> None:  # fmt: skip
    """A marker pass of RSU ``rid``, which has no slot: the zone the marker's frame announces.

    Its beacon is unheard (a weak or drifted RSU, a jammed channel): the
    marker's frame still says where the zone starts (``dist`` beyond it) and,
    unsigned, its speed and length: the speed at most the fallback's
    (:data:`P_FB_SPEED`), the length at least the fallback's (:data:`P_FB_LENGTH`)
    and at most :data:`UNANNOUNCED_LENGTH_MAX_M`, so a forged one can ask for
    little more than an undecoded payload does. The slot holds a
    belief about the zone start itself under both carriageways, each put by
    the fix (``dist`` ahead; on the other carriageway ``dist`` behind), the
    two even: a group's second pass then says which (:func:`_marker`), as it
    does for a slot with its beacon. When the beacon is heard, its own slot
    takes over (:func:`_frame`).
    """
    if _slot_of(SI, i, rid) >= 0 or _ignored(IG, i, rid, s):
        return  # its beacon is heard (tracked, or set aside: passed, the other carriageway's)
    if math.isnan(dist) or math.isnan(fix_s):
        return
    key = UNANNOUNCED_ID - rid
    if _ignored(IG, i, key, s):
        return
    k = _slot_of(SI, i, key)
    if k < 0:
        k = _free_slot(SF, SI, i, s)
        vz = P[P_FB_SPEED] if math.isnan(vz) else min(max(vz, 0.0), P[P_FB_SPEED])
        length = P[P_FB_LENGTH] if math.isnan(length) else max(length, P[P_FB_LENGTH])
        length = min(length, max(UNANNOUNCED_LENGTH_MAX_M, P[P_FB_LENGTH]))
        # The belief is over the zone start itself (no offset); no beacon, no marker
        # distance of its own: each pass says its own.
        _claim(SF, SI, i, k, key, row, s, t, 0.0, length, vz, math.nan)
        SI[i, k, SI_BEARING] = 0
        SI[i, k, SI_GEO] = 0
        SF[i, k, SF_RANGE] = dist + length + 100.0
        SF[i, k, SF_RADIO_LLR] = 0.0
        SF[i, k, SF_ZLO] = math.nan
        SF[i, k, SF_ZEND] = math.nan
        w = 10.0 * sigma + 2.0
        bf.init_grid(HF, GP, GM, i, k, 0, fix_s + dist - w, fix_s + dist + w, math.log(0.5), 0.0)
        bf.init_grid(HF, GP, GM, i, k, 1, fix_s - dist - w, fix_s - dist + w, math.log(0.5), 0.0)
        bf.gnss_reset(GF, i, k)
    SF[i, k, SF_HEARD_T] = t
    SF[i, k, SF_HEARD_S] = s
    _marker(SF, SI, HF, GP, GM, tmp, i, k, fix_s, sigma, dist)


@jit_leaf
def _marker(
    SF: Any, SI: Any, HF: Any, GP: Any, GM: Any, tmp: Any, i: int, k: int, fix_s: float,
    sigma: float, mark: float,
) -> None:  # fmt: skip
    """A marker's fix: the vehicle was level with a marker of the slot's RSU at odometer ``fix_s``.

    ``sigma``: the fix's deviation [m]; ``mark``: how far before the zone
    start the marker stands (:func:`_mark_of`).

    The slot's first fix meets a belief from RSSI, which may be confidently
    wrong: the belief is moved onto the fix's window and doubted
    (:func:`rfbump.ivu.belief.fix_window`, :func:`rfbump.ivu.belief.doubt`).
    A later fix, from the other marker of a group, meets a belief placed by
    the first and is a plain fix: under each carriageway the two markers
    come in opposite orders, so the pair says which one the vehicle is on.
    (No fix says nothing: a marker missed, or not yet passed, is not taken
    for evidence of where the vehicle is.)
    """
    if math.isnan(mark) or math.isnan(fix_s) or mark == SF[i, k, SF_FIXED]:
        return
    first = SI[i, k, SI_MARKED] == 0
    c = SF[i, k, SF_OFF] - mark  # the marker, from the pole along the served direction
    if first:
        bf.doubt(HF, i, k)
    e0 = 0.0
    e1 = 0.0
    for h in range(2):
        if HF[i, k, h, bf.HF_ALIVE] <= 0:
            continue
        ch = c if h == 0 else -c
        if first:
            # The pole, as the fix puts it: p = fix - c; its window, ten deviations wide.
            w = 10.0 * sigma + 2.0
            bf.fix_window(HF, GP, GM, i, k, h, fix_s - ch - w, fix_s - ch + w, SF[i, k, SF_RANGE],
                          tmp)  # fmt: skip
        ev = bf.fix_update(HF, GP, i, k, h, fix_s, ch, sigma)
        bf.normalize(GP, i, k, h)
        bf.regrid(HF, GP, GM, i, k, h, tmp)
        if h == 0:
            e0 = ev
        else:
            e1 = ev
    if first:
        SF[i, k, SF_RADIO_LLR] = 0.0
    SI[i, k, SI_MARKED] += 1
    SF[i, k, SF_FIXED] = mark
    # Odometry now carries the belief from the marker nearest the zone.
    SF[i, k, SF_CARRY] = abs(mark) if first else min(SF[i, k, SF_CARRY], abs(mark))
    _reweigh(HF, i, k, e0, e1)
    SI[i, k, SI_DIRTY] = 1


@jit_inline
def _fix_sigma(P: Any, noise: Any, row: int, v: float) -> float:
    """A marker fix's deviation [m]: the design's, or the survey's if worse, grown with speed.

    (Faster than the survey drove, fewer frames fall in the marker's beam.)
    """
    nr = noise[row]
    return float(max(P[P_MK_SIGMA], nr[st.N_FIX_SD] * math.sqrt(max(v / nr[st.N_FIX_SPEED], 1.0))))
