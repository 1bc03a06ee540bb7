"""The IVU's compiled tick: sensors into beliefs, beliefs into one safety envelope.

The state's layout (the rows of SI, SF, VF and IG) and the helpers that keep its
slots live in :mod:`rfbump.ivu.slots`, a marker's fixes in :mod:`rfbump.ivu.fixes`,
the equations in :mod:`rfbump.ivu.belief`.

One pass over the vehicles of a batch (:func:`step_rows`, Numba when the
``sim`` extra is installed, the same Python otherwise). Per vehicle, per
tick:

1. **Frames.** Each decoded (and, in the secured profile, verified) frame
   goes to the slot of its RSU, opening one (:func:`_open_slot`) the first
   time that RSU is heard: its zone's geometry from the payload, a uniform
   belief over where its pole is, under both hypotheses (this carriageway or
   the other), bounded by how far the site table says the RSU is heard. The
   frame's RSSI updates both (:func:`rfbump.ivu.belief.rssi_update`); frames
   heard within a metre of road of each other make one update (:func:`_rssi`).
   Frames whose payload does not decode, :data:`FALLBACK_FRAMES` of them in
   a row, go to the fallback slot, whose zone is the paper's (6 km/h over
   20 m, 80 m past the pole), until a payload decodes.
2. **Silences and fixes.** An RSU tracked but unheard for a while takes
   down the cells that say it would be heard
   (:func:`rfbump.ivu.belief.silence_update`). A marker's pass (from the marker detector,
   :mod:`rfbump.ivu.marker`) updates its RSU's slot
   (:func:`rfbump.ivu.belief.fix_update`), doubting first what RSSI had
   concluded (:func:`rfbump.ivu.belief.doubt`); a pass for an RSU without a
   slot (set aside on RSSI alone, or not yet heard) waits for its next
   frame, which reopens the slot with it (:func:`_pend`). Until then the
   marker's own frame places a zone (:func:`_unannounced`): where it says
   the zone starts, at the paper's fallback speed or slower, for the fallback
   length or longer (at most 50 m), as an undecoded payload would.
3. **GNSS.** A usable fix (valid, accurate enough) is projected onto each
   slot's zone axis and feeds that slot's two-state filter
   (:func:`rfbump.ivu.belief.gnss_update`); its course, against the zone's
   bearing, settles the carriageway. So does a heading from the vehicle.
4. **Envelope** (:func:`_slot_limit`). For each slot, with :math:`w` the
   weight of "this carriageway" and :math:`\\epsilon` the risk allowed, the
   zone start :math:`z_\\epsilon` that the belief puts the vehicle short of
   with probability :math:`1 - \\epsilon` (the :math:`\\epsilon/w` quantile),
   and the zone end it is past with probability :math:`1 - \\epsilon`:

   .. math::
       v_{lim} = \\sqrt{v_z^2 + 2 a_{plan}\\,\\max(0, (1-k)(z_\\epsilon - s) - v t_{lag})}

   before the zone (:math:`k` the odometer's scale margin), :math:`v_z` from
   :math:`z_\\epsilon` to the zone end, and no limit past it (the slot is done:
   its RSU is ignored from then on). With GNSS in agreement with the grid
   the quantiles are the product's; where they disagree beyond their errors
   the IVU takes the nearer of the two and raises the alarm. The command is
   the least over slots, falling no faster than ``max_decel`` below the
   speed (rule 1).

Modes (:class:`rfbump.ivu.controller.IvuMode`) are reported, not used to
decide: LISTENING (no slot), RANGING (tracking, not limited), BRAKING,
ZONE, RELEASED (the tick a limit ends), IGNORING (every slot is the other
carriageway's), EXEMPT.
"""

from __future__ import annotations

import math
from typing import Any

from rfbump.ivu import belief as bf
from rfbump.ivu import sitetable as st
from rfbump.ivu.fixes import (
    _fix_sigma,
    _mark_of,
    _marker,
    _pend,
    _reopen,
    _unannounced,
    _unseen_span,
)
from rfbump.ivu.geometry import along_cross, angle_diff_deg
from rfbump.ivu.slots import (
    DEFAULT_TICK_S,
    FALLBACK_FRAMES,
    FALLBACK_ID,
    IG_KIND,
    IG_OTHER,
    IG_PASSED,
    IG_UNTIL,
    IGNORED,
    M_BRAKING,
    M_EXEMPT,
    M_IGNORING,
    M_LISTENING,
    M_RANGING,
    M_RELEASED,
    M_ZONE,
    P_BEACON_HZ,
    P_DETECT,
    P_EPS,
    P_FALLBACK,
    P_FB_LENGTH,
    P_FB_OFFSET,
    P_FB_SPEED,
    P_G_BIAS,
    P_G_FAULT_S,
    P_G_FLOOR,
    P_G_GATE,
    P_G_MAXSIG,
    P_G_TAU,
    P_G_UNDETECTED,
    P_HEAD_TOL,
    P_LAG,
    P_MAXDEC,
    P_MK_MISS,
    P_ODO,
    P_OVERSHOOT,
    P_PLAN,
    P_RELEASE,
    P_RX_SD,
    P_SECURED,
    P_SLOT_TIMEOUT,
    P_TARGET,
    P_TEMPER,
    P_VZ_MAX,
    SF_BIN_N,
    SF_BIN_S,
    SF_BIN_S0,
    SF_BIN_Y,
    SF_CARRY,
    SF_COSB,
    SF_COSLAT,
    SF_FIRST,
    SF_HEARD_S,
    SF_HEARD_T,
    SF_LAT0,
    SF_LEN,
    SF_LON0,
    SF_OFF,
    SF_RADIO_LLR,
    SF_RANGE,
    SF_SILENT_S,
    SF_SINB,
    SF_VZ,
    SF_W,
    SF_ZEND,
    SF_ZEND_T,
    SF_ZLO,
    SF_ZLO_T,
    SF_ZMED,
    SF_ZSD,
    SI_ALARM,
    SI_BEARING,
    SI_DIRTY,
    SI_DONE,
    SI_GEO,
    SI_ID,
    SI_MARKED,
    SI_ROW,
    SLOTS,
    UNANNOUNCED_ID,
    VF_LAST_T,
    VF_LIMIT,
    VF_PEND_ID,
    VF_PEND_W,
    VF_POLES_AFTER,
    VF_START,
    VF_UNDECODED,
    VI_MODE,
    VI_SLOT,
    _claim,
    _free,
    _free_slot,
    _ignored,
    _kill,
    _restore,
    _reweigh,
    _row_of,
    _save,
    _set_aside,
    _slot_of,
)
from rfbump.jit import jit_inline, jit_leaf, jit_nrt_free


@jit_leaf
def _open_slot(
    SF: Any, SI: Any, HF: Any, GP: Any, GM: Any, GF: Any, i: int, k: int, rsu_id: int,
    s: float, t: float, noise: Any, row: int, off: float, length: float, vz: float,
    mark: float, bearing: float, lat0: float, lon0: float, start: float, after: float,
    tab: Any, detect: float, offset_sd: float, tmp: Any,
) -> None:  # fmt: skip
    """Start tracking RSU ``rsu_id`` in slot ``k``: its zone, and a belief on both carriageways.

    Where the pole can be when the RSU is first heard: up to the site table's
    range ahead (and a margin); behind the vehicle only if it passed the pole
    before it began to listen (``start``, the odometer at its first tick): a
    pole passed while listening would have been heard; behind, at most as far
    as the zone's end, and not before ``after`` (no pole before it: where the
    vehicle came onto a road it did not hear before; -inf when unknown).
    The road since ``start`` was silent: that is an update too.
    """
    _claim(SF, SI, i, k, rsu_id, row, s, t, off, length, vz, mark)
    SF[i, k, SF_CARRY] = abs(off)  # odometry carries the belief from the pole to the zone
    rng = 1.3 * noise[row, st.N_RANGE] + 100.0
    back = 1.3 * noise[row, st.N_RANGE_BACK] + 100.0
    SF[i, k, SF_RANGE] = max(rng, back)
    SI[i, k, SI_BEARING] = 0 if math.isnan(bearing) else 1
    SI[i, k, SI_GEO] = 0 if (math.isnan(lat0) or math.isnan(lon0)) else 1
    if SI[i, k, SI_BEARING] == 1:
        b = bearing * math.pi / 180.0
        SF[i, k, SF_SINB] = math.sin(b)
        SF[i, k, SF_COSB] = math.cos(b)
    if SI[i, k, SI_GEO] == 1:
        SF[i, k, SF_LAT0] = lat0
        SF[i, k, SF_LON0] = lon0
        SF[i, k, SF_COSLAT] = math.cos(lat0 * math.pi / 180.0)
    behind = abs(off) + length + 50.0
    lo0 = min(max(s - behind if start > s - behind else s, after), s)
    lo1 = min(max(s - 50.0 if start > s - 50.0 else s, after), s)
    # h = 0: pole ahead within range (or the zone not yet left); h = 1: the other
    # carriageway, approaching the pole from the zone's side.
    bf.init_grid(HF, GP, GM, i, k, 0, lo0, s + rng, math.log(0.5), offset_sd)
    bf.init_grid(HF, GP, GM, i, k, 1, lo1, s + back, math.log(0.5), offset_sd)
    bf.gnss_reset(GF, i, k)
    # Heard only now: the road behind, driven while listening, was silent (once).
    step = min(max(0.5 * noise[row, st.N_DECORR], 10.0), 50.0)
    reach = min(s - start, rng, 60.0 * step)
    e0 = 0.0
    e1 = 0.0
    if reach >= step:
        e0 = bf.never_heard_update(
            HF, GP, i, k, 0, s, reach, step, tab, row, noise[row, st.N_SHADOW],
            noise[row, st.N_FADE], detect,
        )  # fmt: skip
        e1 = bf.never_heard_update(
            HF, GP, i, k, 1, s, reach, step, tab, row, noise[row, st.N_SHADOW],
            noise[row, st.N_FADE], detect,
        )  # fmt: skip
        bf.normalize(GP, i, k, 0)
        bf.normalize(GP, i, k, 1)
    for h in range(2):
        bf.regrid(HF, GP, GM, i, k, h, tmp)
    _reweigh(HF, i, k, e0, e1)
    SF[i, k, SF_ZLO] = math.nan
    SF[i, k, SF_ZEND] = math.nan


@jit_inline
def _radio_reweigh(SF: Any, SI: Any, HF: Any, i: int, k: int, ev0: float, ev1: float) -> None:
    """The radio's (RSSI and silence) log evidence: all of it before a marker fix, bounded after.

    Once a marker has fixed the slot, the radio's evidence on the carriageway
    is that of a model which fails, with :data:`rfbump.ivu.belief.RSSI_FAILURE`,
    in a way that fits neither carriageway's profile (a site drifted since its
    survey): the likelihood ratio of everything heard since the fix,
    :math:`[(1-f) L_0 + f L_m] / [(1-f) L_1 + f L_m]` with the failed model's
    :math:`L_m` as good as the better of the two, lies within
    :math:`[f/(1-f), (1-f)/f]`. Nor does it move the pole a fix placed
    (:func:`_rssi`, :func:`_silence`): the same model error, correlated over the
    whole approach, would drag the fix over thousands of frames; odometry
    carries the fix to the zone, as it carries a balise's for a train.
    """
    if SI[i, k, SI_MARKED] == 0:
        _reweigh(HF, i, k, ev0, ev1)
        return
    if HF[i, k, 0, bf.HF_ALIVE] <= 0 or HF[i, k, 1, bf.HF_ALIVE] <= 0:
        return
    cap = math.log((1.0 - bf.RSSI_FAILURE) / bf.RSSI_FAILURE)
    was = SF[i, k, SF_RADIO_LLR]
    now = was + ev0 - ev1
    SF[i, k, SF_RADIO_LLR] = now
    _reweigh(HF, i, k, min(max(now, -cap), cap) - min(max(was, -cap), cap), 0.0)


#: A slot's frames heard within this much road [m] make one RSSI observation ...
RSSI_BIN_MAX_M = 1.0
#: ... and within this share of the site's shadowing decorrelation distance.
RSSI_BIN_DECORR = 0.1


@jit_inline
def _rssi(
    SF: Any, SI: Any, HF: Any, GP: Any, GM: Any, tmp: Any, tab: Any, noise: Any, P: Any,
    i: int, k: int, s: float, t: float, rssi: float, v: float,
) -> None:  # fmt: skip
    """A frame's RSSI, gathered into its slot's observation (applied by :func:`_flush`).

    Frames a vehicle hears over a short stretch of road share their profile
    value and their shadowing; only the fast fading differs between them. So
    frames heard within :func:`_bin_span` of the first make one observation:
    their mean RSSI at their mean odometer, with the fading's variance divided
    by their number (the Kalman filter of :func:`rfbump.ivu.belief.rssi_update`
    would reach nearly the same place one frame at a time). A vehicle at
    speed hears each frame farther on than that and updates with each at
    once, as before; one crawling to a zone updates once a bin, not once a
    frame.
    """
    SF[i, k, SF_HEARD_T] = t
    SF[i, k, SF_HEARD_S] = s
    SF[i, k, SF_SILENT_S] = s
    if SF[i, k, SF_BIN_N] <= 0:
        SF[i, k, SF_BIN_N] = 0.0
        SF[i, k, SF_BIN_Y] = 0.0
        SF[i, k, SF_BIN_S] = 0.0
        SF[i, k, SF_BIN_S0] = s
    SF[i, k, SF_BIN_N] += 1.0
    SF[i, k, SF_BIN_Y] += rssi
    SF[i, k, SF_BIN_S] += s
    _flush(SF, SI, HF, GP, GM, tmp, tab, noise, P, i, k, s, v, False)


@jit_inline
def _bin_span(noise: Any, row: int) -> float:
    """How much road one RSSI observation may gather [m] (:func:`_rssi`)."""
    return min(RSSI_BIN_MAX_M, RSSI_BIN_DECORR * noise[row, st.N_DECORR])


@jit_inline
def _flush(
    SF: Any, SI: Any, HF: Any, GP: Any, GM: Any, tmp: Any, tab: Any, noise: Any, P: Any,
    i: int, k: int, s: float, v: float, now: bool,
) -> None:  # fmt: skip
    """Apply the slot's gathered observation: ``now``, or once the next frame, heard a
    beacon period on at speed ``v``, would lie beyond its span."""
    n = SF[i, k, SF_BIN_N]
    if n <= 0:
        return
    row = SI[i, k, SI_ROW]
    if not now and abs(s - SF[i, k, SF_BIN_S0]) + v / P[P_BEACON_HZ] < _bin_span(noise, row):
        return
    SF[i, k, SF_BIN_N] = 0.0
    _observe(SF, SI, HF, GP, GM, tmp, tab, noise, P, i, k, SF[i, k, SF_BIN_S] / n,
             SF[i, k, SF_BIN_Y] / n, n)  # fmt: skip


@jit_inline
def _observe(
    SF: Any, SI: Any, HF: Any, GP: Any, GM: Any, tmp: Any, tab: Any, noise: Any, P: Any,
    i: int, k: int, s: float, rssi: float, n: float,
) -> None:  # fmt: skip
    """Update both hypotheses with an observation: the mean RSSI of ``n`` frames at ``s``."""
    row = SI[i, k, SI_ROW]
    fixed = SI[i, k, SI_MARKED] > 0
    e0 = 0.0
    e1 = 0.0
    for h in range(2):
        if HF[i, k, h, bf.HF_ALIVE] <= 0:
            continue
        if fixed:
            _save(GP, i, k, h, tmp)
        # The log evidence of the observation under h (the prior summing to 1).
        ev_h = bf.rssi_update(
            HF, GP, GM, i, k, h, s, rssi, tab, row,
            noise[row, st.N_SHADOW], noise[row, st.N_FADE] / math.sqrt(n), noise[row, st.N_DECORR],
            P[P_TEMPER], tmp,
        )  # fmt: skip
        if fixed:
            _restore(GP, i, k, h, tmp)  # the fix's place stands (_radio_reweigh)
        else:
            bf.normalize(GP, i, k, h)
            bf.regrid(HF, GP, GM, i, k, h, tmp)
        if h == 0:
            e0 = ev_h
        else:
            e1 = ev_h
    _radio_reweigh(SF, SI, HF, i, k, e0, e1)
    SI[i, k, SI_DIRTY] = 1


@jit_inline
def _silence(
    SF: Any, SI: Any, HF: Any, GP: Any, GM: Any, tmp: Any, tab: Any, noise: Any, P: Any,
    i: int, k: int, s: float, t: float,
) -> None:  # fmt: skip
    """The RSU unheard for two beacon periods and half a decorrelation distance: a silence."""
    row = SI[i, k, SI_ROW]
    if t - SF[i, k, SF_HEARD_T] < 2.0 / P[P_BEACON_HZ]:
        return
    if s - SF[i, k, SF_SILENT_S] < max(0.5 * noise[row, st.N_DECORR], 2.0):
        return
    SF[i, k, SF_SILENT_S] = s
    fixed = SI[i, k, SI_MARKED] > 0
    e0 = 0.0
    e1 = 0.0
    for h in range(2):
        if HF[i, k, h, bf.HF_ALIVE] <= 0:
            continue
        if fixed:
            _save(GP, i, k, h, tmp)
        ev = bf.silence_update(
            HF, GP, GM, i, k, h, s, tab, row, noise[row, st.N_SHADOW], noise[row, st.N_FADE],
            P[P_DETECT],
        )  # fmt: skip
        if fixed:
            _restore(GP, i, k, h, tmp)
        else:
            bf.normalize(GP, i, k, h)
            bf.regrid(HF, GP, GM, i, k, h, tmp)
        if h == 0:
            e0 = ev
        else:
            e1 = ev
    _radio_reweigh(SF, SI, HF, i, k, e0, e1)
    SI[i, k, SI_DIRTY] = 1


@jit_inline
def _gnss(
    SF: Any, SI: Any, HF: Any, GF: Any, P: Any, i: int, k: int, s: float, t: float,
    lat: float, lon: float, sigma: float, course: float,
) -> None:  # fmt: skip
    if SI[i, k, SI_BEARING] == 1 and not math.isnan(course):
        bearing = math.atan2(SF[i, k, SF_SINB], SF[i, k, SF_COSB]) * 180.0 / math.pi
        diff = angle_diff_deg(course, bearing)
        if diff <= P[P_HEAD_TOL] and HF[i, k, 1, bf.HF_ALIVE] > 0:
            _kill(HF, i, k, 1)
            HF[i, k, 0, bf.HF_LOGW] = 0.0
            SI[i, k, SI_DIRTY] = 1
        elif diff >= 180.0 - P[P_HEAD_TOL] and HF[i, k, 0, bf.HF_ALIVE] > 0:
            _kill(HF, i, k, 0)
            HF[i, k, 1, bf.HF_LOGW] = 0.0
            SI[i, k, SI_DIRTY] = 1
    if SI[i, k, SI_GEO] == 0 or SI[i, k, SI_BEARING] == 0 or math.isnan(lat):
        return
    along, _cross = along_cross(
        lat, lon, SF[i, k, SF_LAT0], SF[i, k, SF_LON0], SF[i, k, SF_COSLAT],
        SF[i, k, SF_SINB], SF[i, k, SF_COSB],
    )  # fmt: skip
    # The zone start on the odometer, as this fix puts it: z = s - along (s at the fix).
    SI[i, k, SI_DIRTY] = 1
    bf.gnss_update(
        GF, i, k, t, s - along, along, max(sigma, P[P_G_FLOOR]), P[P_G_BIAS], P[P_G_TAU],
        P[P_ODO], P[P_G_GATE], P[P_G_FAULT_S],
    )  # fmt: skip


@jit_inline
def _spread(med: float, q: float, zq: float, odo_sd: float) -> float:
    """The distance from the median to a quantile, the odometer's error added in quadrature.

    ``med - q`` is the belief's own spread there; the odometer's scale error
    over the distance it carries adds a normal term of deviation ``odo_sd``
    (``zq`` its standard-normal quantile). Exact for two normals; for a
    belief with heavier tails (a fix's), larger than the exact convolution's.
    """
    d = med - q
    o = zq * odo_sd
    return math.copysign(math.sqrt(d * d + o * o), d if d != 0.0 else zq)


@jit_inline
def _quantiles(
    SF: Any,
    SI: Any,
    HF: Any,
    GP: Any,
    GF: Any,
    P: Any,
    i: int,
    k: int,
    s: float,
    tmp: Any,
) -> None:
    """The slot's zone start and end at both risks (the envelope's and the target's).

    The belief is the grid times the marker's silence (:func:`_unseen_span`,
    :func:`rfbump.ivu.belief.unseen_update`), applied here to the grid as it
    is now and undone afterwards: the silence is a step in the pole at a place
    that moves with the odometer, which the grid's resampling would smear if it
    were folded in once (mass resampled behind the step was never taken down).
    GNSS fused once its filter has settled (and through its outages and rejected
    epochs since), or not; the odometer's error added in quadrature (:func:`_spread`).
    """
    w = math.exp(HF[i, k, 0, bf.HF_LOGW]) if HF[i, k, 0, bf.HF_ALIVE] > 0 else 0.0
    SF[i, k, SF_W] = w
    if w <= P[P_EPS]:
        SF[i, k, SF_ZLO] = math.inf
        SF[i, k, SF_ZLO_T] = math.inf
        SF[i, k, SF_ZEND] = -math.inf
        SF[i, k, SF_ZEND_T] = -math.inf
        SF[i, k, SF_ZMED] = math.nan
        return
    lo_u, hi_u = _unseen_span(SF, SI, HF, P, i, k, s)
    silent = hi_u - lo_u >= 1.0
    if silent:
        for j in range(bf.CELLS):
            tmp[j] = GP[i, k, 0, j]
        bf.unseen_update(HF, GP, i, k, 0, lo_u, hi_u, P[P_MK_MISS])
        bf.normalize(GP, i, k, 0)
    q = P[P_EPS] / w
    qt = min(P[P_TARGET] / w, 0.5)
    off = SF[i, k, SF_OFF]
    length = SF[i, k, SF_LEN]
    p_lo = bf.quantile(HF, GP, i, k, 0, q)
    p_hi = bf.quantile(HF, GP, i, k, 0, 1.0 - q)
    t_lo = bf.quantile(HF, GP, i, k, 0, qt)
    t_hi = bf.quantile(HF, GP, i, k, 0, 1.0 - qt)
    p_med = bf.quantile(HF, GP, i, k, 0, 0.5)
    fused = False
    if bf.gnss_settled(GF, i, k):
        # Its own deviation, and what a fault under the gate could move it (in quadrature).
        sd = math.sqrt(max(GF[i, k, bf.GF_PZZ], 1e-6) + P[P_G_UNDETECTED] ** 2)
        pg = GF[i, k, bf.GF_Z] - off  # the pole, as GNSS puts it
        # Agreement: the grid does not rule out the GNSS's 5-sigma interval at the
        # envelope's own risk. A disagreement is a fault, latched for the slot: a
        # spoofer that the radio caught once is not believed again on this zone.
        agree = bf.mass_between(HF, GP, i, k, 0, pg - 5.0 * sd - 2.0, pg + 5.0 * sd + 2.0)
        if agree > P[P_EPS] and SI[i, k, SI_ALARM] == 0:
            lo = bf.product_quantile(HF, GP, i, k, 0, q, pg, sd)
            hi = bf.product_quantile(HF, GP, i, k, 0, 1.0 - q, pg, sd)
            if not (math.isnan(lo) or math.isnan(hi)):
                p_lo, p_hi = lo, hi
                t_lo = bf.product_quantile(HF, GP, i, k, 0, qt, pg, sd)
                t_hi = bf.product_quantile(HF, GP, i, k, 0, 1.0 - qt, pg, sd)
                p_med = bf.product_quantile(HF, GP, i, k, 0, 0.5, pg, sd)
                fused = True
        else:
            # They disagree: the nearer zone start and the later end of the two, and say so.
            z = bf.norm_ppf(q)
            zt = bf.norm_ppf(qt)
            p_lo = min(p_lo, pg + z * sd)
            p_hi = max(p_hi, pg - z * sd)
            t_lo = min(t_lo, pg + zt * sd)
            t_hi = max(t_hi, pg - zt * sd)
            SI[i, k, SI_ALARM] = 1
    # The odometer's scale error over the distance odometry carries the belief
    # (from the pole, or from the marker once passed) moves the zone as much;
    # GNSS in agreement places the zone directly, and odometry carries nothing far.
    carry = 0.0 if fused else P[P_ODO] * SF[i, k, SF_CARRY]
    end_carry = carry + P[P_ODO] * length
    ze = -bf.norm_ppf(q)
    zt = -bf.norm_ppf(qt)
    SF[i, k, SF_ZMED] = p_med + off
    SF[i, k, SF_ZLO] = p_med + off - _spread(p_med, p_lo, ze, carry)
    SF[i, k, SF_ZLO_T] = p_med + off - _spread(p_med, t_lo, zt, carry)
    SF[i, k, SF_ZEND] = p_med + off + length + _spread(p_hi, p_med, ze, end_carry)
    SF[i, k, SF_ZEND_T] = p_med + off + length + _spread(t_hi, p_med, zt, end_carry)
    SF[i, k, SF_ZSD] = (p_hi - p_lo) / 2.0
    if silent:
        for j in range(bf.CELLS):
            GP[i, k, 0, j] = tmp[j]


@jit_inline
def _curve(vz: float, plan: float, room: float) -> float:
    """The braking curve: :math:`\\sqrt{v_z^2 + 2 a_{plan} room}` (``vz`` where no room is left)."""
    if room <= 0.0:
        return vz
    return math.sqrt(vz * vz + 2.0 * plan * room)


@jit_inline
def _slot_limit(SF: Any, SI: Any, P: Any, i: int, k: int, s: float, v: float) -> float:
    """The envelope of one slot (module docstring); marks the slot done once past its zone."""
    if SF[i, k, SF_W] <= P[P_EPS]:
        return math.inf
    if s > SF[i, k, SF_ZEND]:
        SI[i, k, SI_DONE] = 1
        return math.inf
    vz = SF[i, k, SF_VZ]
    vmax = max(P[P_VZ_MAX] - P[P_OVERSHOOT], vz)
    if s > SF[i, k, SF_ZEND_T]:
        return float(vmax)  # past the end but for the envelope's risk: the bump's bound still holds
    # The distance left is measured by the odometer: at worst its scale error short.
    shrink = 1.0 - 3.0 * P[P_ODO]
    lag = v * P[P_LAG]
    bound = _curve(vmax, P[P_PLAN], (SF[i, k, SF_ZLO] - s) * shrink - lag)
    target = _curve(vz, P[P_PLAN], (SF[i, k, SF_ZLO_T] - s) * shrink - lag)
    return min(bound, target)


@jit_inline
def _frame(
    SF: Any, SI: Any, HF: Any, GP: Any, GM: Any, GF: Any, VF: Any, IG: Any, tmp: Any, P: Any,
    tab: Any, noise: Any, ids: Any, i: int, s: float, t: float, rid: int, dec: bool,
    vz: float, length: float, off: float, mark: float, bear: float, lat: float, lon: float,
    s_f: float, rssi: float, v: float,
) -> None:  # fmt: skip
    """One frame of vehicle ``i``: to its RSU's slot (opened the first time), its RSSI an update.

    A frame whose payload did not decode counts towards the fallback zone;
    :data:`FALLBACK_FRAMES` of them in a row open the fallback slot.
    """
    generic = ids.shape[0] - 1
    if not dec:
        VF[i, VF_UNDECODED] += 1.0
        if P[P_FALLBACK] <= 0 or VF[i, VF_UNDECODED] < FALLBACK_FRAMES:
            return
        rid = FALLBACK_ID
    else:
        VF[i, VF_UNDECODED] = 0.0
        kf = _slot_of(SI, i, FALLBACK_ID)
        if kf >= 0:
            _free(SI, i, kf)  # a payload decodes after all: its own slot takes over
    if rid != FALLBACK_ID and _ignored(IG, i, rid, s):
        return
    k = _slot_of(SI, i, rid)
    if k < 0:
        k = _free_slot(SF, SI, i, s)
        row = _row_of(ids, rid)
        if rid == FALLBACK_ID:
            _open_slot(SF, SI, HF, GP, GM, GF, i, k, rid, s, t, noise, generic,
                       P[P_FB_OFFSET], P[P_FB_LENGTH], P[P_FB_SPEED], math.nan,
                       math.nan, math.nan, math.nan, VF[i, VF_START],
                       VF[i, VF_POLES_AFTER], tab, P[P_DETECT], P[P_RX_SD],
                       tmp)  # fmt: skip
        else:
            vz = min(max(vz, 0.0), P[P_VZ_MAX])
            _open_slot(SF, SI, HF, GP, GM, GF, i, k, rid, s, t, noise, row,
                       off, length, vz, mark, bear, lat, lon, VF[i, VF_START],
                       VF[i, VF_POLES_AFTER], tab, P[P_DETECT], P[P_RX_SD], tmp)  # fmt: skip
            ku = _slot_of(SI, i, UNANNOUNCED_ID - rid)
            if VF[i, VF_PEND_ID] == rid:
                if ku >= 0 and HF[i, ku, 0, bf.HF_ALIVE] > 0:
                    # The carriageway as the marker's passes put it.
                    VF[i, VF_PEND_W] = math.exp(HF[i, ku, 0, bf.HF_LOGW])
                _reopen(SF, SI, HF, GP, GM, VF, tmp, i, k)
                if ku >= 0:
                    _free(SI, i, ku)  # the beacon's zone, with the fix, takes over
    _rssi(SF, SI, HF, GP, GM, tmp, tab, noise, P, i, k, s_f, t, rssi, v)


@jit_nrt_free
def step_rows(
    n: int, t_s: Any, v_mps: Any, odo_m: Any, exempt: Any, heading: Any,
    f_first: Any, f_rsu: Any, f_rssi: Any, f_dec: Any, f_ver: Any, f_vz: Any, f_len: Any,
    f_off: Any, f_mark: Any, f_bear: Any, f_lat: Any, f_lon: Any, f_odo: Any,
    mk_rsu: Any, mk_odo: Any, mk_lead: Any, mk_dist: Any, mk_vz: Any, mk_len: Any,
    g_valid: Any, g_lat: Any, g_lon: Any, g_sigma: Any, g_course: Any, g_t: Any,
    P: Any, tab: Any, noise: Any, ids: Any,
    SF: Any, SI: Any, HF: Any, GP: Any, GM: Any, GF: Any, VF: Any, VI: Any, IG: Any, tmp: Any,
    o_limit: Any, o_mode: Any, o_prev: Any, o_dist: Any, o_sd: Any, o_dir: Any, o_rsu: Any,
    o_alarm: Any, o_fallback: Any,
) -> None:  # fmt: skip
    """Advance vehicles ``0..n-1`` by one tick (see the module docstring); outputs ``o_*``.

    Frames are flat and sorted by vehicle: vehicle ``i``'s are
    ``f_first[i]:f_first[i + 1]``.
    """
    release = P[P_RELEASE]
    for i in range(n):
        s = odo_m[i]
        t = t_s[i]
        v = v_mps[i]
        o_prev[i] = VI[i, VI_MODE]
        if math.isnan(VF[i, VF_START]):
            VF[i, VF_START] = s
        if exempt[i]:
            VF[i, VF_LIMIT] = release
            VI[i, VI_MODE] = M_EXEMPT
            o_limit[i], o_mode[i], o_dist[i], o_sd[i] = release, M_EXEMPT, math.nan, math.nan
            o_dir[i], o_rsu[i], o_alarm[i], o_fallback[i] = 0, -1, False, False
            continue
        # 1. frames
        for f in range(f_first[i], f_first[i + 1]):
            if P[P_SECURED] > 0 and not f_ver[f]:
                continue
            # Where the frame was heard (a receiver between ticks says), else here.
            s_f = s if math.isnan(f_odo[f]) else min(f_odo[f], s)
            _frame(SF, SI, HF, GP, GM, GF, VF, IG, tmp, P, tab, noise, ids, i, s, t,
                   f_rsu[f], f_dec[f], f_vz[f], f_len[f], f_off[f], f_mark[f], f_bear[f],
                   f_lat[f], f_lon[f], s_f, f_rssi[f], v)  # fmt: skip
        # 2-3. silences, markers and GNSS
        gnss_live = g_valid[i] and g_sigma[i] <= P[P_G_MAXSIG] and not math.isnan(g_lat[i])
        for k in range(SLOTS):
            if SI[i, k, SI_ID] == -1:
                continue
            # An observation gathered (_rssi) is applied before a fix or a silence.
            _flush(SF, SI, HF, GP, GM, tmp, tab, noise, P, i, k, s, v, mk_rsu[i] == SI[i, k, SI_ID])
            if SI[i, k, SI_ID] >= 0:  # an RSU's slot (not a fallback's)
                _silence(SF, SI, HF, GP, GM, tmp, tab, noise, P, i, k, s, t)
            if mk_rsu[i] == SI[i, k, SI_ID]:
                _marker(SF, SI, HF, GP, GM, tmp, i, k, mk_odo[i],
                        _fix_sigma(P, noise, SI[i, k, SI_ROW], v),
                        _mark_of(SF, i, k, mk_lead[i]))  # fmt: skip
            lo_u, hi_u = _unseen_span(SF, SI, HF, P, i, k, s)
            if hi_u - lo_u >= 1.0:
                SI[i, k, SI_DIRTY] = 1  # the marker's silence grows with every metre
            if gnss_live:
                # The odometer when the fix was taken (it is up to an epoch old).
                s_fix = s - v * min(max(t - g_t[i], 0.0), 2.0)
                _gnss(SF, SI, HF, GF, P, i, k, s_fix, g_t[i], g_lat[i], g_lon[i], g_sigma[i],
                      g_course[i])  # fmt: skip
            elif not math.isnan(heading[i]):
                _gnss(SF, SI, HF, GF, P, i, k, s, t, math.nan, math.nan, math.nan, heading[i])
        if mk_rsu[i] >= 0:
            row = _row_of(ids, mk_rsu[i])
            sig = _fix_sigma(P, noise, row, v)
            if P[P_FALLBACK] > 0:
                _unannounced(SF, SI, HF, GP, GM, GF, IG, tmp, P, i, mk_rsu[i], mk_odo[i], sig,
                             mk_dist[i], mk_vz[i], mk_len[i], s, t, row)  # fmt: skip
            _pend(VF, SI, IG, i, mk_rsu[i], mk_odo[i], sig, mk_lead[i], s)
        # 4. envelope
        lim = release
        bind = -1
        tracking = False
        ignoring = True
        alarm = False
        for k in range(SLOTS):
            if SI[i, k, SI_ID] == -1:
                continue
            if SI[i, k, SI_ID] != FALLBACK_ID and HF[i, k, 0, bf.HF_ALIVE] <= 0:
                _set_aside(SF, SI, IG, i, k, s, IG_OTHER)
                continue
            # Freed when unheard long and driven past anywhere its zone could be.
            if (
                t - SF[i, k, SF_HEARD_T] > P[P_SLOT_TIMEOUT]
                and s - SF[i, k, SF_FIRST]
                > SF[i, k, SF_RANGE] + abs(SF[i, k, SF_OFF]) + SF[i, k, SF_LEN]
            ):
                _free(SI, i, k)
                continue
            if SI[i, k, SI_DIRTY] == 1:
                _quantiles(SF, SI, HF, GP, GF, P, i, k, s, tmp)
                SI[i, k, SI_DIRTY] = 0
            cand = _slot_limit(SF, SI, P, i, k, s, v)
            if SI[i, k, SI_DONE] == 1:
                _set_aside(SF, SI, IG, i, k, s, IG_PASSED)
                continue
            tracking = True
            if SF[i, k, SF_W] > P[P_EPS]:
                ignoring = False
            alarm = alarm or SI[i, k, SI_ALARM] == 1
            if cand < lim:
                lim = cand
                bind = k
        for q in range(IGNORED):
            if IG[i, q, IG_KIND] == IG_OTHER and s < IG[i, q, IG_UNTIL]:
                tracking = True  # an RSU heard, known to be the other carriageway's
        # Rule 1: never more than max_decel below what the vehicle does now,
        # over the time since the last tick.
        dt = t - VF[i, VF_LAST_T]
        if not (dt > 0.0 and dt <= 1.0):
            dt = DEFAULT_TICK_S
        VF[i, VF_LAST_T] = t
        floor = min(VF[i, VF_LIMIT], v) - P[P_MAXDEC] * dt
        if lim < floor:
            lim = max(floor, 0.0)
        lim = min(lim, release)
        was = VI[i, VI_MODE]
        if bind >= 0:
            in_zone = s >= SF[i, bind, SF_ZLO]
            mode = M_ZONE if in_zone else M_BRAKING
        elif tracking:
            mode = M_IGNORING if ignoring else M_RANGING
        else:
            mode = M_LISTENING
        if mode in (M_RANGING, M_LISTENING, M_IGNORING) and was in (M_BRAKING, M_ZONE):
            mode = M_RELEASED
        VI[i, VI_MODE] = mode
        VI[i, VI_SLOT] = bind
        VF[i, VF_LIMIT] = lim
        o_limit[i] = lim
        o_mode[i] = mode
        o_alarm[i] = alarm
        if bind >= 0:
            o_dist[i] = SF[i, bind, SF_ZMED] - s
            o_sd[i] = SF[i, bind, SF_ZSD]
            key = SI[i, bind, SI_ID]
            o_rsu[i] = UNANNOUNCED_ID - key if key <= UNANNOUNCED_ID else key
            o_dir[i] = 1
            o_fallback[i] = key < 0  # undecoded payloads, or a marker without its beacon
        else:
            o_dist[i], o_sd[i], o_rsu[i] = math.nan, math.nan, -1
            o_dir[i] = -1 if (tracking and ignoring) else 0
            o_fallback[i] = False
