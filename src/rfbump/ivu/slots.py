"""The IVU state's layout (the rows of its arrays) and the helpers that keep its slots.

The controller's state (:class:`rfbump.ivu.controller.IvuState`) is a few
arrays per batch of vehicles: per slot (an RSU tracked) its floats ``SF`` and
ints ``SI``, the beliefs of :mod:`rfbump.ivu.belief` (``HF``, ``GP``, ``GM``,
``GF``), per vehicle ``VF`` and ``VI``, and the RSUs set aside, ``IG``. The
constants below name their rows; the helpers find, free, set aside and
weigh slots for :mod:`rfbump.ivu.kernel` and :mod:`rfbump.ivu.fixes`.
"""

from __future__ import annotations

import math
from typing import Any

from rfbump.ivu import belief as bf
from rfbump.jit import jit_inline, jit_leaf

#: Slots (RSUs tracked at once) per vehicle.
SLOTS = 8
#: RSUs set aside per vehicle (passed, or the other carriageway's), and the rows of
#: IG (shape (n, IGNORED, IG_ROWS)): the RSU's id, the odometer until which its
#: frames are ignored (out of its earshot), why (IG_PASSED, IG_OTHER), and the
#: weight its belief gave the served carriageway then.
IGNORED = 8
IG_ID, IG_UNTIL, IG_KIND, IG_W = range(4)
IG_ROWS = 4
IG_PASSED, IG_OTHER = 0.0, 1.0
#: The fallback slot's RSU id (frames whose payload did not decode).
FALLBACK_ID = -2
#: The slot of a marker heard without its beacon is keyed ``UNANNOUNCED_ID - rsu_id``.
UNANNOUNCED_ID = -3

# Modes (the values of rfbump.ivu.controller.IvuMode).
M_LISTENING, M_RANGING, M_BRAKING, M_ZONE, M_RELEASED, M_IGNORING, M_EXEMPT = (
    0,
    4,
    6,
    7,
    9,
    10,
    11,
)

# Parameters packed in order (rfbump.ivu.controller._packed).
(P_EPS, P_PLAN, P_MAXDEC, P_LAG, P_ODO, P_MK_SIGMA, P_G_BIAS,
 P_G_TAU, P_G_FLOOR, P_G_GATE, P_G_MAXSIG, P_HEAD_TOL, P_RELEASE, P_SECURED, P_FALLBACK,
 P_SLOT_TIMEOUT, P_VZ_MAX, P_FB_SPEED, P_FB_LENGTH, P_FB_OFFSET, P_DETECT,
 P_BEACON_HZ, P_TARGET, P_OVERSHOOT, P_RX_SD, P_TEMPER, P_G_FAULT_S,
 P_G_UNDETECTED, P_MK_MISS) = range(29)  # fmt: skip
P_COUNT = 29

# Per-slot floats (SF, shape (n, SLOTS, SF_ROWS)).
(SF_OFF, SF_LEN, SF_VZ, SF_MARK, SF_LAT0, SF_LON0, SF_COSLAT, SF_SINB, SF_COSB, SF_FIRST,
 SF_HEARD_T, SF_HEARD_S, SF_ZLO, SF_ZEND, SF_ZMED, SF_ZSD, SF_W, SF_RANGE, SF_SILENT_S,
 SF_CARRY, SF_ZLO_T, SF_ZEND_T, SF_UNSEEN, SF_FIXED, SF_RADIO_LLR, SF_BIN_N, SF_BIN_Y,
 SF_BIN_S, SF_BIN_S0) = range(29)  # fmt: skip
SF_ROWS = 29
# SF_BIN_*: the RSSI observation being gathered (rfbump.ivu.kernel._rssi): its frames,
# the sums of their RSSI [dBm] and odometers [m], and the first one's odometer.
# Per-slot ints (SI, shape (n, SLOTS, SI_ROWS)); SI_MARKED: marker fixes taken, SF_FIXED:
# the last one's marker distance (a group's two markers are told apart by it), and
# SF_RADIO_LLR the radio's carriageway evidence since the first (:func:`_radio_reweigh`).
SI_ID, SI_ROW, SI_DONE, SI_MARKED, SI_ALARM, SI_BEARING, SI_GEO, SI_DIRTY = range(8)
SI_ROWS = 8
# Per-vehicle floats (VF) and ints (VI).
# VF_PEND_*: a marker's fix for an RSU without a slot (none heard yet, or set aside):
# its id (NaN: none), the odometer at the fix, the fix's deviation and the weight
# the served carriageway had when its RSU was set aside (NaN: never tracked).
(VF_LIMIT, VF_UNDECODED, VF_START, VF_POLES_AFTER, VF_LAST_T, VF_PEND_ID, VF_PEND_ODO,
 VF_PEND_SIG, VF_PEND_W, VF_PEND_LEAD) = range(10)  # fmt: skip
VF_ROWS = 10
#: The tick assumed when the time since the last is unknown (the first) or implausible [s].
DEFAULT_TICK_S = 0.1
#: Frames in a row whose payload did not decode before they mean the fallback zone.
FALLBACK_FRAMES = 20
VI_MODE, VI_SLOT = range(2)
VI_ROWS = 2


@jit_inline
def _kill(HF: Any, i: int, k: int, h: int) -> None:
    HF[i, k, h, bf.HF_ALIVE] = 0.0
    HF[i, k, h, bf.HF_LOGW] = -math.inf


@jit_inline
def _free(SI: Any, i: int, k: int) -> None:
    SI[i, k, SI_ID] = -1
    SI[i, k, SI_DONE] = 0
    SI[i, k, SI_MARKED] = 0
    SI[i, k, SI_ALARM] = 0


@jit_inline
def _claim(
    SF: Any, SI: Any, i: int, k: int, key: int, row: int, s: float, t: float, off: float,
    length: float, vz: float, mark: float,
) -> None:  # fmt: skip
    """Slot ``k`` now tracks ``key`` (at odometer ``s``, time ``t``): its zone, no fix yet.

    ``row``: its site table row; ``off``, ``length``, ``vz``, ``mark``: the zone
    start's offset from the pole, its length and speed, its marker's distance.
    """
    SI[i, k, SI_ID] = key
    SI[i, k, SI_ROW] = row
    SI[i, k, SI_DONE] = 0
    SI[i, k, SI_MARKED] = 0
    SI[i, k, SI_ALARM] = 0
    SF[i, k, SF_OFF] = off
    SF[i, k, SF_LEN] = length
    SF[i, k, SF_VZ] = vz
    SF[i, k, SF_MARK] = mark
    SF[i, k, SF_FIXED] = math.nan
    SF[i, k, SF_FIRST] = s
    SF[i, k, SF_HEARD_T] = t
    SF[i, k, SF_HEARD_S] = s
    SF[i, k, SF_SILENT_S] = s
    SF[i, k, SF_UNSEEN] = s
    SF[i, k, SF_BIN_N] = 0.0


@jit_inline
def _slot_of(SI: Any, i: int, rsu_id: int) -> int:
    for k in range(SLOTS):
        if SI[i, k, SI_ID] == rsu_id:
            return k
    return -1


@jit_inline
def _free_slot(SF: Any, SI: Any, i: int, s: float) -> int:
    """A free slot, else the one least likely to be this carriageway's (then heard longest ago)."""
    for k in range(SLOTS):
        if SI[i, k, SI_ID] == -1:
            return k
    best, w_best, when = 0, math.inf, math.inf
    for k in range(SLOTS):
        w = SF[i, k, SF_W] if not math.isnan(SF[i, k, SF_W]) else 0.5
        if w < w_best or (w == w_best and SF[i, k, SF_HEARD_T] < when):
            best, w_best, when = k, w, SF[i, k, SF_HEARD_T]
    return best


@jit_inline
def _ignored(IG: Any, i: int, rsu_id: int, s: float) -> bool:
    """Whether ``rsu_id`` is set aside at odometer ``s``."""
    for q in range(IGNORED):  # noqa: SIM110 (Numba compiles no generator)
        if IG[i, q, IG_ID] == rsu_id and s < IG[i, q, IG_UNTIL]:
            return True
    return False


@jit_leaf
def _set_aside(SF: Any, SI: Any, IG: Any, i: int, k: int, s: float, kind: float) -> None:
    """Free slot ``k``; its RSU's frames are ignored until the vehicle is out of its earshot.

    (Passed: its zone is behind. The other carriageway's: this belief's
    hypothesis "served" is dead and could never come back.)
    """
    rid = SI[i, k, SI_ID]
    q_use, until = 0, math.inf
    for q in range(IGNORED):
        if IG[i, q, IG_ID] == rid:
            q_use = q
            break
        if IG[i, q, IG_UNTIL] < until:
            q_use, until = q, IG[i, q, IG_UNTIL]
    IG[i, q_use, IG_ID] = rid
    IG[i, q_use, IG_UNTIL] = s + SF[i, k, SF_RANGE]
    IG[i, q_use, IG_KIND] = kind
    IG[i, q_use, IG_W] = SF[i, k, SF_W]
    _free(SI, i, k)


@jit_inline
def _save(GP: Any, i: int, k: int, h: int, tmp: Any) -> None:
    """Copy the cells of belief ``(i, k, h)`` to ``tmp`` (:func:`_restore` puts them back)."""
    for j in range(bf.CELLS):
        tmp[j] = GP[i, k, h, j]


@jit_inline
def _restore(GP: Any, i: int, k: int, h: int, tmp: Any) -> None:
    for j in range(bf.CELLS):
        GP[i, k, h, j] = tmp[j]


@jit_inline
def _reweigh(HF: Any, i: int, k: int, ev0: float, ev1: float) -> None:
    """Add each hypothesis's log evidence to its log weight and normalize the two.

    (Every update of a slot's belief ends here: its quantiles are then stale.)
    """
    a = HF[i, k, 0, bf.HF_LOGW] + ev0 if HF[i, k, 0, bf.HF_ALIVE] > 0 else -math.inf
    b = HF[i, k, 1, bf.HF_LOGW] + ev1 if HF[i, k, 1, bf.HF_ALIVE] > 0 else -math.inf
    top = max(a, b)
    if top == -math.inf:
        return
    norm = top + math.log(math.exp(a - top) + math.exp(b - top))
    HF[i, k, 0, bf.HF_LOGW] = a - norm
    HF[i, k, 1, bf.HF_LOGW] = b - norm
    # The other carriageway's belief is dropped once negligible (cost only: it
    # never makes a vehicle brake); this carriageway's only when far below any
    # risk the envelope weighs.
    if HF[i, k, 1, bf.HF_ALIVE] > 0 and b - norm < math.log(1e-12):
        _kill(HF, i, k, 1)
    if HF[i, k, 0, bf.HF_ALIVE] > 0 and a - norm < math.log(1e-15):
        _kill(HF, i, k, 0)


@jit_inline
def _row_of(ids: Any, rid: int) -> int:
    """The site table's row of RSU ``rid`` (the last, the generic model's, if not surveyed)."""
    generic = int(ids.shape[0] - 1)
    for r in range(generic):
        if ids[r] == rid:
            return r
    return generic
