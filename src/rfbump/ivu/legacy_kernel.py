"""The IVU controller's tick, one vehicle at a time, compiled (the one implementation).

:func:`rfbump.ivu.controller.step` (the public entry point the simulator, the
SUMO co-simulation, the runtime daemon and the HIL rig call) checks its inputs
and calls :func:`step_rows` here, which runs the operation protocol for every
row of the structure-of-arrays state in one loop. The ``fit`` estimator's
filter bank (:class:`rfbump.ivu.ranging.RangeBank`) and the eq. (6) filter bank
(:class:`rfbump.ivu.filters.FirBank`) call the same per-row functions, so there
is one copy of every rule.

Why a per-vehicle loop and not NumPy expressions: a tick is some 300 array
expressions, each walking every vehicle whether or not anything happens to it.
At the batch sizes the callers use (one vehicle in the daemon, tens in SUMO,
8,192 per chunk in the simulator) NumPy's per-call overhead (about 1 µs an
expression) or its full passes dominate; one compiled pass does only the work
each vehicle's state needs (a vehicle that hears nothing and holds nothing is
a handful of comparisons). The logic reads as the paper's protocol does, one
vehicle at a time. Measured with ``benchmarks/bench_ivu.py``.

With Numba (``rfbump.jit``) these functions are compiled; without it the same
Python runs as it is (slow for big batches, identical results).

Parameters reach the kernel packed into one float64 vector (:func:`pack`),
index names ``P_*``; the state's arrays are passed one by one, in the order of
:class:`rfbump.ivu.controller.IvuState`'s fields.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from rfbump.jit import jit, jit_inline, jit_nrt_free

# --- modes (the codes of rfbump.ivu.controller.IvuMode) ---------------------------
LISTENING, DECODING, ACQUIRING, DEPARTING, RANGING, ARMED = 0, 1, 2, 3, 4, 5
BRAKING, ZONE, RELEASING, RELEASED, IGNORING, EXEMPT = 6, 7, 8, 9, 10, 11
N_MODES = 12

#: The peak detector's bounded history: slots, and odometer step between them [m].
RING_SLOTS = 16
RING_STEP_M = 5.0
LN10 = math.log(10.0)

EST_THRESHOLD, EST_INVERSION, EST_FIT = 0, 1, 2

# --- packed parameters ---------------------------------------------------------
(
    P_EST,
    P_SECURED,
    P_FALLBACK,
    P_ACQ_S,
    P_EARLY,
    P_MIN_SAMPLES,
    P_REF_DBM,
    P_DIR_LLR,
    P_LAMBDA,
    P_K,
    P_ARM_SIGMA,
    P_MAX_DEC,
    P_PLAN_DEC,
    P_LAG_S,
    P_RELEASE,
    P_REL_ACC,
    P_MAX_VZ,
    P_MIN_VZ,
    P_FB_VZ,
    P_FB_LEN,
    P_FB_OFF,
    P_FB_MARGIN,
    P_LOST_S,
    P_PASS_DROP,
    P_PASS_CONFIRM,
    P_PASS_SMOOTH,
    P_PASS_CREDIT,
    P_NEAR_DROP,
    P_NEAR_WINDOW,
    P_NEAR_HOLD,
    P_SERVED_MEM,
    P_SWITCH_DB,
    P_BEACON_TO,
    P_MAX_LIMITED,
    P_REF_DIST,
    # path-loss model
    P_A,
    P_N,
    P_SIGMA_DB,
    P_A_SIGMA,
    P_H,
    P_SHADOW_SIGMA,
    P_FADE_SIGMA,
    P_DECORR,
    # fit estimator
    P_GATE,
    P_DRIFT,
    P_LLR_CAP,
    P_PEAK_DROP,
    P_PEAK_TRAVEL,
    P_PEAK_SIGMA,
    P_PEAK_GATE,
    P_PEAK_OFFSET,
    P_PEAK_SMOOTH,
    P_PEAK_ALPHA,
    P_NEAR_FREEZE,
    P_PEAK_CONFIRM,
    P_PEAK_RISE,
    P_PEAK_LEVEL,
    P_CHI2,
    P_PEAK_LATE,
    # two-stage braking
    P_TWO_STAGE,
    P_APP_SPEED,
    P_APP_DK,
    P_APP_HOLD,
    P_APP_GAP,
    P_APP_SIGMA,
    P_ZONE_MARGIN,
    # choosing between RSUs
    P_SWITCH_SMOOTH,
    P_SWITCH_N,
    P_SWITCH_HOLD,
    P_BOUND_WINDOW,
    P_ZONE_LIFT,
    P_SIZE,
) = range(72)

# --- rows of the state's ``alt`` array: the switch comparison's two smoothers --------
# A_SM, A_S, A_T, A_N: the other RSU's smoothed RSSI [dBm], odometer [m] and time [s]
# of its last frame, frames counted; A_OWN, A_OWN_S: the tracked RSU's smoothed
# RSSI [dBm] and the odometer of its last frame [m]; A_PSM, A_PLAG, A_PMAX, A_PMAX_S,
# A_P0: the other RSU's RSSI smoothed like the pass detector's (``pass_smoothing_m``),
# that smoother's lag [m], its maximum [dBm], where that was (lag-corrected) and
# where the smoother started [m] (item 31).
A_SM, A_S, A_T, A_N, A_OWN, A_OWN_S = range(6)
A_PSM, A_PLAG, A_PMAX, A_PMAX_S, A_P0, ALT_ROWS = range(6, 12)
#: In the first stage of braking (the limit at the approach speed), a smoothed
#: RSSI this much deeper than ``near_drop_db`` below its maximum sets the
#: near-peak cap wherever that maximum was (session 6's trace on the wet road:
#: a shadowing maximum 170 m before the pole, above the pole's own peak, stood
#: outside ``near_window_m``; no cap was set, the estimate receded, and the
#: vehicle crossed the zone at the approach speed). A cap from such a maximum
#: may be far too early; a pass counted from it is undone when the RSU's RSSI
#: comes back (see the reopening rule) [dB].
NEAR_DEEP_DB = 4.0
#: A departure called on an RSU whose smoothed RSSI maximum reached the site
#: model's level at this distance is a pass of its pole: its zone may lie ahead [m].
PASSED_LEVEL_M = 100.0
#: ... and came at least this far into the track: the RSSI rose into it and
#: fell, a pass. A track's first maximum is no such evidence: the RSSI falls
#: from there past a shadowing maximum far out, and a track begun just past an
#: omnidirectional pole falls the same way whether the pole is 20 m behind or
#: 20 m ahead (placing it braked such a vehicle past the zone) [m].
PASSED_RISE_M = 40.0
#: ... unless a switch had ended a track of this RSU with an approach call at
#: most this far before the new track began (item 27) [m].
APPROACHED_M = 300.0
#: An odometric hold covering a zone outlasts its episode's ``max_limited_s`` by
#: the time to cross the rest of the zone at the zone speed plus this [s].
HOLD_SLACK_S = 30.0
#: The switch's fast path: this many frames of the other RSU suffice when it is
#: SWITCH_FAST_FACTOR times ``switch_margin_db`` stronger (made when, while
#: braking for the tracked RSU, the other's frames came seconds apart; with the
#: tick's second frame they come every tick).
SWITCH_FAST_FRAMES = 3.0
SWITCH_FAST_FACTOR = 3.0
# --- rows of the state's ``served_pass`` array, per remembered RSU (item 32) ------------
# S_MAX: the pass detector's maximum when the vehicle was released from it [dBm];
# S_SM, S_LAST, S_START: its frames heard since, smoothed like the pass detector's
# (``pass_smoothing_m``), the odometer of the last and of the first [m].
S_MAX, S_SM, S_LAST, S_START, SERVED_ROWS = range(5)
#: A remembered RSU whose smoothed RSSI rises this far above the maximum its
#: pass was counted from is ahead after all: a pole passed falls behind it and
#: never comes back to its maximum (a true pass's maximum is the pole's) [dB].
SERVED_RISE_DB = 6.0


def alt_init(n: int) -> np.ndarray:
    """The ``alt`` state of ``n`` vehicles: nothing heard."""
    a = np.zeros((ALT_ROWS, n))
    a[A_SM] = np.nan
    a[A_OWN] = np.nan
    a[A_T] = -np.inf
    a[A_PSM] = np.nan
    a[A_PMAX] = -np.inf
    a[A_PMAX_S] = np.nan
    return a


def served_pass_init(slots: int, n: int) -> np.ndarray:
    """The ``served_pass`` state of ``n`` vehicles with ``slots`` remembered RSUs: none."""
    a = np.zeros((SERVED_ROWS, slots, n))
    a[S_MAX] = -np.inf
    a[S_SM] = np.nan
    return a


def pack_model(out: np.ndarray, model: Any) -> None:
    """Write a :class:`~rfbump.ivu.ranging.PathLossModel` into a parameter vector."""
    out[P_A] = model.rssi_1m_dbm
    out[P_N] = model.exponent
    out[P_SIGMA_DB] = model.sigma_db
    out[P_A_SIGMA] = model.intercept_sigma_db
    out[P_H] = model.lateral_offset_m
    out[P_SHADOW_SIGMA] = model.shadow_sigma_db
    out[P_FADE_SIGMA] = model.fading_sigma_db
    out[P_DECORR] = model.decorrelation_m


def pack_fit(out: np.ndarray, fit: Any) -> None:
    """Write a :class:`~rfbump.ivu.ranging.FitParams` into a parameter vector."""
    out[P_GATE] = fit.gate_sigma
    out[P_DRIFT] = fit.intercept_drift_db
    out[P_LLR_CAP] = fit.llr_cap
    out[P_PEAK_DROP] = fit.peak_drop_db
    out[P_PEAK_TRAVEL] = fit.peak_min_travel_m
    out[P_PEAK_SIGMA] = fit.peak_sigma_m
    out[P_PEAK_GATE] = fit.peak_gate_m
    out[P_PEAK_OFFSET] = fit.peak_offset_m
    out[P_PEAK_SMOOTH] = fit.peak_smoothing_m
    out[P_PEAK_ALPHA] = fit.peak_alpha_max
    out[P_NEAR_FREEZE] = fit.near_freeze_m
    out[P_PEAK_CONFIRM] = fit.peak_confirm_m
    out[P_PEAK_RISE] = fit.peak_rise_db
    out[P_PEAK_LEVEL] = fit.peak_level_m
    out[P_CHI2] = 1.0 if fit.peak_chi2_gate else 0.0
    out[P_PEAK_LATE] = fit.peak_late_m


def pack(p: Any) -> np.ndarray:
    """Pack an :class:`~rfbump.ivu.controller.IvuParams` into the kernel's vector."""
    out = np.zeros(P_SIZE)
    out[P_EST] = {"threshold": EST_THRESHOLD, "inversion": EST_INVERSION, "fit": EST_FIT}[
        p.estimator
    ]
    out[P_SECURED] = 1.0 if p.secured else 0.0
    out[P_FALLBACK] = 1.0 if p.fallback_enabled and not p.secured else 0.0
    out[P_ACQ_S] = p.acquisition_s
    out[P_EARLY] = 1.0 if p.early_decision else 0.0
    out[P_MIN_SAMPLES] = p.min_samples
    out[P_REF_DBM] = p.reference_rssi_dbm
    out[P_DIR_LLR] = p.direction_llr
    out[P_LAMBDA] = p.trend_forgetting
    out[P_K] = p.k_sigma
    out[P_ARM_SIGMA] = p.arm_sigma_m
    out[P_MAX_DEC] = p.max_decel_mps2
    out[P_PLAN_DEC] = p.plan_decel_mps2
    out[P_LAG_S] = p.limiter_lag_s
    out[P_RELEASE] = p.release_limit_mps
    out[P_REL_ACC] = p.release_accel_mps2
    out[P_MAX_VZ] = p.max_zone_speed_mps
    out[P_MIN_VZ] = p.min_zone_speed_mps
    out[P_FB_VZ] = p.fallback_zone_speed_mps
    out[P_FB_LEN] = p.fallback_zone_length_m
    out[P_FB_OFF] = p.fallback_zone_offset_m
    out[P_FB_MARGIN] = p.fallback_margin_db
    out[P_LOST_S] = p.lost_s
    out[P_PASS_DROP] = p.pass_drop_db
    out[P_PASS_CONFIRM] = p.pass_confirm_m
    out[P_PASS_SMOOTH] = p.pass_smoothing_m
    out[P_PASS_CREDIT] = p.pass_credit_m
    out[P_NEAR_DROP] = p.near_drop_db
    out[P_NEAR_WINDOW] = p.near_window_m
    out[P_BOUND_WINDOW] = p.bound_window_m
    out[P_ZONE_LIFT] = p.zone_lift_mps
    out[P_NEAR_HOLD] = p.near_hold_db
    out[P_SERVED_MEM] = p.served_memory_m
    out[P_SWITCH_DB] = p.switch_margin_db
    out[P_SWITCH_SMOOTH] = p.switch_smoothing_m
    out[P_SWITCH_N] = p.switch_min_frames
    out[P_SWITCH_HOLD] = p.switch_hold_m
    out[P_BEACON_TO] = p.beacon_timeout_s
    out[P_MAX_LIMITED] = p.max_limited_s
    out[P_REF_DIST] = p.reference_distance_m
    out[P_TWO_STAGE] = 1.0 if p.two_stage else 0.0
    out[P_APP_SPEED] = p.approach_speed_mps
    out[P_APP_DK] = max(p.approach_k_sigma - p.k_sigma, 0.0)
    out[P_APP_HOLD] = p.approach_hold_m
    out[P_APP_GAP] = p.approach_frame_gap_s
    out[P_APP_SIGMA] = p.approach_sigma_m
    out[P_ZONE_MARGIN] = p.zone_margin_m
    pack_model(out, p.pathloss)
    pack_fit(out, p.fit)
    return out


# --- scalar helpers with NumPy's NaN rules ------------------------------------------
@jit_inline
def _mn(a: float, b: float) -> float:
    """``numpy.minimum``: NaN if either is NaN."""
    if a != a or b != b:
        return math.nan
    return a if a < b else b


@jit_inline
def _mx(a: float, b: float) -> float:
    """``numpy.maximum``: NaN if either is NaN."""
    if a != a or b != b:
        return math.nan
    return a if a > b else b


@jit_inline
def _fmin(a: float, b: float) -> float:
    """``numpy.fmin``: the other one if one is NaN."""
    if a != a:
        return b
    if b != b:
        return a
    return a if a < b else b


@jit_inline
def _fmax(a: float, b: float) -> float:
    """``numpy.fmax``: the other one if one is NaN."""
    if a != a:
        return b
    if b != b:
        return a
    return a if a > b else b


@jit_inline
def _clip(x: float, lo: float, hi: float) -> float:
    """``numpy.clip``."""
    return _mn(_mx(x, lo), hi)


@jit_inline
def _finite(x: float) -> bool:
    return not (math.isnan(x) or math.isinf(x))


# --- the eq. (6) filter bank ------------------------------------------------------
@jit_inline
def fir_reset(i: int, buf: Any, count: Any, head: Any) -> None:
    """Forget row ``i``'s history."""
    for k in range(buf.shape[1]):
        buf[i, k] = 0.0
    count[i] = 0
    head[i] = 0


@jit_inline
def fir_push(i: int, x: float, buf: Any, count: Any, head: Any) -> None:
    """Feed ``x`` to row ``i``'s filter."""
    taps = buf.shape[1]
    buf[i, head[i]] = x
    head[i] = (head[i] + 1) % taps
    count[i] = min(count[i] + 1, taps)


@jit_inline
def fir_output(i: int, buf: Any, count: Any) -> float:
    """Row ``i``'s eq. (6) mean over the samples it has (NaN before any)."""
    if count[i] <= 0:
        return math.nan
    total = 0.0
    for k in range(buf.shape[1]):
        total += buf[i, k]
    return total / float(count[i])


@jit
def fir_reset_rows(mask: Any, buf: Any, count: Any, head: Any) -> None:
    """:func:`fir_reset` on every row where ``mask`` is true."""
    for i in range(mask.shape[0]):
        if mask[i]:
            fir_reset(i, buf, count, head)


@jit
def fir_push_rows(x: Any, mask: Any, buf: Any, count: Any, head: Any) -> None:
    """:func:`fir_push` on every row where ``mask`` is true."""
    for i in range(mask.shape[0]):
        if mask[i]:
            fir_push(i, x[i], buf, count, head)


@jit
def fir_output_rows(buf: Any, count: Any, out: Any) -> None:
    """:func:`fir_output` of every row into ``out``."""
    for i in range(out.shape[0]):
        out[i] = fir_output(i, buf, count)


# --- the fit estimator's bank -------------------------------------------------------
@jit_inline
def bank_reset(
    i: int,
    samples: Any,
    llr: Any,
    peak_rssi: Any,
    peak_fixed: Any,
    cand_s: Any,
    peak_rise: Any,
    ring_s: Any,
    ring_last: Any,
) -> None:
    """Forget row ``i``'s track."""
    samples[i] = 0
    llr[i] = 0.0
    peak_rssi[i] = -math.inf
    peak_fixed[i] = False
    cand_s[i] = math.nan
    peak_rise[i] = 0.0
    for k in range(ring_s.shape[0]):
        ring_s[k, i] = math.inf
    ring_last[i] = -math.inf


@jit
def bank_reset_rows(
    mask: Any,
    samples: Any,
    llr: Any,
    peak_rssi: Any,
    peak_fixed: Any,
    cand_s: Any,
    peak_rise: Any,
    ring_s: Any,
    ring_last: Any,
) -> None:
    """:func:`bank_reset` on every row where ``mask`` is true."""
    for i in range(mask.shape[0]):
        if mask[i]:
            bank_reset(i, samples, llr, peak_rssi, peak_fixed, cand_s, peak_rise, ring_s, ring_last)


@jit_inline
def bank_update(
    i: int,
    s: float,
    r: float,
    x: Any,
    pc: Any,
    s0: Any,
    last_s: Any,
    llr: Any,
    samples: Any,
    peak_rssi: Any,
    peak_s: Any,
    peak_fixed: Any,
    smooth: Any,
    cand_s: Any,
    peak_rise: Any,
    smooth_lag: Any,
    ring_s: Any,
    ring_dbm: Any,
    ring_head: Any,
    ring_last: Any,
    P: Any,
) -> None:
    """Advance row ``i`` of the bank by one raw RSSI sample ``r`` at odometer ``s``.

    The equations are in :class:`rfbump.ivu.ranging.RangeBank`'s docstring.
    """
    n_exp = P[P_N]
    c = LN10 / (10.0 * n_exp)
    f_var = P[P_FADE_SIGMA] ** 2
    b_var = P[P_SHADOW_SIGMA] ** 2
    a_var = max(P[P_A_SIGMA] ** 2, 1e-6)
    h2 = P[P_H] ** 2
    if samples[i] == 0:
        d = 10.0 ** ((P[P_A] - r) / (10.0 * n_exp))
        d0 = _mx(math.sqrt(_mx(d * d - h2, 0.0)), 1.0)
        th0 = math.log(d0)
        tt = c * c * (a_var + b_var + f_var)
        for hyp in range(2):
            x[0, hyp, i] = th0
            x[1, hyp, i] = P[P_A]
            x[2, hyp, i] = 0.0
            pc[0, hyp, i] = tt
            pc[1, hyp, i] = c * a_var
            pc[2, hyp, i] = c * b_var
            pc[3, hyp, i] = a_var
            pc[4, hyp, i] = 0.0
            pc[5, hyp, i] = b_var
        s0[i] = s
        peak_rssi[i] = -math.inf
        smooth[i] = r
        smooth_lag[i] = 0.0
    else:
        _ekf(i, s, r, x, pc, s0, last_s, llr, peak_fixed, P, f_var, b_var, h2)
        # Smooth over distance for the peak detector: fast fading averages out
        # over metres, not over samples (a slow vehicle takes many per metre).
        step_m = abs(s - last_s[i])
        alpha = _mn(1.0 - math.exp(-step_m / P[P_PEAK_SMOOTH]), P[P_PEAK_ALPHA])
        smooth[i] += alpha * (r - smooth[i])
        smooth_lag[i] = (1.0 - alpha) * (smooth_lag[i] + step_m)
    samples[i] += 1
    last_s[i] = s
    _peak(
        i, s, x, pc, s0, llr, peak_rssi, peak_s, peak_fixed, smooth, cand_s, peak_rise,
        smooth_lag, ring_s, ring_dbm, ring_head, ring_last, P,
    )  # fmt: skip


@jit_inline
def _ekf(
    i: int,
    s: float,
    r: float,
    x: Any,
    pc: Any,
    s0: Any,
    last_s: Any,
    llr: Any,
    peak_fixed: Any,
    P: Any,
    f_var: float,
    b_var: float,
    h2: float,
) -> None:
    """One predict/update of both hypotheses of row ``i``."""
    n_exp = P[P_N]
    travel = abs(s - last_s[i])
    rho = math.exp(-travel / P[P_DECORR])
    q_a = P[P_DRIFT] ** 2
    ds = s - s0[i]
    llr_old = llr[i]
    frozen_ahead = bool(peak_fixed[i])
    ll0 = 0.0
    ll1 = 0.0
    for hyp in range(2):
        sign = 1.0 if hyp == 0 else -1.0
        th = x[0, hyp, i]
        a = x[1, hyp, i]
        b = x[2, hyp, i]
        ptt = pc[0, hyp, i]
        pta = pc[1, hyp, i]
        ptb = pc[2, hyp, i]
        paa = pc[3, hyp, i]
        pab = pc[4, hyp, i]
        pbb = pc[5, hyp, i]
        # Predict: shadowing decays toward 0, its variance toward b_var.
        b = rho * b
        ptb = rho * ptb
        pab = rho * pab
        pbb = rho * rho * pbb + (1.0 - rho * rho) * b_var
        paa = paa + q_a
        e = math.exp(th)
        xr = sign * e - ds
        q = xr * xr + h2
        pred = a + b - 5.0 * n_exp * math.log10(q)
        ht = -(10.0 * n_exp / LN10) * xr * sign * e / q
        innov = r - pred
        # P H^T with H = [ht, 1, 1]
        pht = ptt * ht + pta + ptb
        pha = pta * ht + paa + pab
        phb = ptb * ht + pab + pbb
        s_var = pht * ht + pha + phb + f_var
        lim = P[P_GATE] * math.sqrt(s_var)
        y = _clip(innov, -lim, lim)
        inv = 1.0 / s_var
        ll = -0.5 * (y * y * inv + math.log(s_var))
        # The "ahead" state is not updated after the peak fix, nor near the
        # estimated RSU, where the model's gradient flips sign and the
        # linearization misleads; while it is frozen the likelihood ratio is
        # not advanced either (a frozen filter against an adapting one is no
        # fair test).
        if hyp == 0:
            ll0 = ll
            if P[P_NEAR_FREEZE] > 0.0:
                frozen_ahead = frozen_ahead or (abs(xr) < P[P_NEAR_FREEZE] and llr_old > 0.0)
            w = 0.0 if frozen_ahead else inv
        else:
            ll1 = ll
            w = inv
        g = y * w
        x[0, hyp, i] = _clip(th + pht * g, 0.0, 12.0)
        x[1, hyp, i] = a + pha * g
        x[2, hyp, i] = b + phb * g
        pc[0, hyp, i] = _mx(ptt - pht * pht * w, 1e-8)
        pc[1, hyp, i] = pta - pht * pha * w
        pc[2, hyp, i] = ptb - pht * phb * w
        pc[3, hyp, i] = _mx(paa - pha * pha * w, 1e-6)
        pc[4, hyp, i] = pab - pha * phb * w
        pc[5, hyp, i] = _mx(pbb - phb * phb * w, 1e-6)
    step_llr = 0.0 if frozen_ahead else ll0 - ll1
    llr[i] = _clip(llr_old + step_llr, -P[P_LLR_CAP], P[P_LLR_CAP])


@jit_inline
def _peak(
    i: int,
    s: float,
    x: Any,
    pc: Any,
    s0: Any,
    llr: Any,
    peak_rssi: Any,
    peak_s: Any,
    peak_fixed: Any,
    smooth: Any,
    cand_s: Any,
    peak_rise: Any,
    smooth_lag: Any,
    ring_s: Any,
    ring_dbm: Any,
    ring_head: Any,
    ring_last: Any,
    P: Any,
) -> None:
    """The RSSI peak as a position fix (see ``FitParams``), row ``i``."""
    f = smooth[i]
    higher = f > peak_rssi[i] and not peak_fixed[i]
    if higher:
        peak_rssi[i] = f
        # The exponential smoother lags behind the vehicle by its mean delay.
        peak_s[i] = s - smooth_lag[i]
    if s - ring_last[i] >= RING_STEP_M:
        slot = ring_head[i]
        ring_s[slot, i] = s
        ring_dbm[slot, i] = f
        ring_head[i] = (slot + 1) % ring_s.shape[0]
        ring_last[i] = s
    # A shadowing dip recovers, a pass keeps falling: a candidate is dropped
    # when the RSSI climbs back to within half the drop of the peak.
    if f > peak_rssi[i] - 0.5 * P[P_PEAK_DROP] or higher:
        cand_s[i] = math.nan
    # A fix: filtered RSSI well below its maximum, the vehicle well past it,
    # the ahead hypothesis winning, and the filter agreeing roughly.
    e0 = math.exp(x[0, 0, i])
    rsu = s0[i] + e0
    gate_var = e0 * e0 * pc[0, 0, i]
    at = peak_s[i] - P[P_PEAK_OFFSET]
    # A shadowing maximum far out is weaker than the pass: the peak must be at
    # least as strong as the model (with this vehicle's intercept) says the
    # RSSI is ``peak_level_m`` from the RSU.
    level = x[1, 0, i] - 10.0 * P[P_N] * math.log10(P[P_PEAK_LEVEL])
    gate = P[P_GATE]
    cand = (
        not peak_fixed[i]
        and f <= peak_rssi[i] - P[P_PEAK_DROP]
        and s - peak_s[i] >= P[P_PEAK_TRAVEL]
        and llr[i] > 0.0
        and abs(rsu - at) <= P[P_PEAK_GATE]
        and peak_rssi[i] >= level
        and (P[P_CHI2] == 0.0 or (rsu - at) ** 2 <= gate * gate * (gate_var + P[P_PEAK_SIGMA] ** 2))
        and at > s0[i] + 1.0
    )
    if cand and math.isnan(cand_s[i]):
        # How much the RSSI rose into the maximum: the smoothed RSSI at least
        # ``peak_min_travel_m`` before it, from the ring sampled every
        # ``RING_STEP_M`` (a pass rises as steeply as it falls; a shadowing
        # maximum seldom does both).
        cut = peak_s[i] - P[P_PEAK_TRAVEL]
        best = -math.inf
        k = 0
        back = False
        for j in range(ring_s.shape[0]):
            if ring_s[j, i] <= cut:
                if not back or ring_s[j, i] > best:
                    best = ring_s[j, i]
                    k = j
                back = True
        rise = peak_rssi[i] - ring_dbm[k, i] if back else 0.0
        peak_rise[i] = rise
        if rise >= P[P_PEAK_RISE]:
            cand_s[i] = s
    if not (cand and s - cand_s[i] >= P[P_PEAK_CONFIRM]):
        return
    e = at - s0[i]
    z = math.log(e)
    r_fix = (P[P_PEAK_SIGMA] / e) ** 2
    # Linear measurement of theta: H = [1, 0, 0].
    ph0 = pc[0, 0, i]
    ph1 = pc[1, 0, i]
    ph2 = pc[2, 0, i]
    s_var = ph0 + r_fix
    y = z - x[0, 0, i]
    x[0, 0, i] += ph0 * (y / s_var)
    x[1, 0, i] += ph1 * (y / s_var)
    x[2, 0, i] += ph2 * (y / s_var)
    pc[0, 0, i] -= ph0 * ph0 / s_var
    pc[1, 0, i] -= ph0 * ph1 / s_var
    pc[2, 0, i] -= ph0 * ph2 / s_var
    pc[3, 0, i] -= ph1 * ph1 / s_var
    pc[4, 0, i] -= ph1 * ph2 / s_var
    pc[5, 0, i] -= ph2 * ph2 / s_var
    pc[0, 0, i] = _mx(pc[0, 0, i], 1e-8)
    peak_fixed[i] = True


@jit_inline
def bank_direction(
    i: int, threshold: float, x: Any, s0: Any, last_s: Any, llr: Any, samples: Any, peak_fixed: Any
) -> int:
    """+1 approaching, -1 departing or passed, 0 undecided (``RangeBank.direction``)."""
    if samples[i] == 0:
        return 0
    ahead = llr[i] > threshold
    behind = llr[i] < -threshold
    pos = s0[i] + math.exp(x[0, 0, i])
    fixed = bool(peak_fixed[i])
    passed = (ahead or fixed) and (fixed or pos < last_s[i])
    if passed or behind:
        return -1
    return 1 if ahead else 0


@jit_inline
def bank_position(
    i: int, k_sigma: float, floor_m: float, x: Any, pc: Any, s0: Any, samples: Any, peak_fixed: Any
) -> tuple[float, float, float, float]:
    """Median, sigma, low and high bound of row ``i``'s RSU position (``rsu_position_m``)."""
    if samples[i] == 0:
        return math.nan, math.nan, math.nan, math.nan
    e = math.exp(x[0, 0, i])
    # Model error the filter does not know about: a floor on the position's
    # spread (the peak fix's own spread already includes it).
    floor = 0.0 if peak_fixed[i] else floor_m
    sd = math.sqrt(pc[0, 0, i] + (floor / _mx(e, 1.0)) ** 2)
    return (
        s0[i] + e,
        e * sd,
        s0[i] + e * math.exp(-k_sigma * sd),
        s0[i] + e * math.exp(k_sigma * sd),
    )


@jit
def bank_update_rows(
    mask: Any,
    odometer: Any,
    rssi: Any,
    x: Any,
    pc: Any,
    s0: Any,
    last_s: Any,
    llr: Any,
    samples: Any,
    peak_rssi: Any,
    peak_s: Any,
    peak_fixed: Any,
    smooth: Any,
    cand_s: Any,
    peak_rise: Any,
    smooth_lag: Any,
    ring_s: Any,
    ring_dbm: Any,
    ring_head: Any,
    ring_last: Any,
    P: Any,
) -> None:
    """:func:`bank_update` on every row where ``mask`` is true."""
    for i in range(mask.shape[0]):
        if mask[i]:
            bank_update(
                i, odometer[i], rssi[i], x, pc, s0, last_s, llr, samples, peak_rssi, peak_s,
                peak_fixed, smooth, cand_s, peak_rise, smooth_lag, ring_s, ring_dbm, ring_head,
                ring_last, P,
            )  # fmt: skip


@jit
def bank_readout_rows(
    k_sigma: float,
    threshold: float,
    floor_m: float,
    x: Any,
    pc: Any,
    s0: Any,
    last_s: Any,
    llr: Any,
    samples: Any,
    peak_fixed: Any,
    pos: Any,
    sig: Any,
    low: Any,
    high: Any,
    direction: Any,
) -> None:
    """Position bounds and direction of every row (``rsu_position_m``, ``direction``)."""
    for i in range(pos.shape[0]):
        pos[i], sig[i], low[i], high[i] = bank_position(
            i, k_sigma, floor_m, x, pc, s0, samples, peak_fixed
        )
        direction[i] = bank_direction(i, threshold, x, s0, last_s, llr, samples, peak_fixed)


# --- the operation protocol -----------------------------------------------------------
@jit_inline
def _profile(togo_m: float, vz: float, decel: float) -> float:
    """Speed allowed ``togo_m`` before the zone, eq. (2); unknown (NaN) allows only ``vz``."""
    xx = _mx(togo_m, 0.0) if _finite(togo_m) else 0.0
    return math.sqrt(vz * vz + 2.0 * decel * xx)


@jit_inline
def _brake_now(pos: float, low: float, off: float, vz: float, s: float, v: float, P: Any) -> bool:
    """Whether the braking point is reached (see the controller's docstring)."""
    excess = _mx(v * v - vz * vz, 0.0)
    lag = v * P[P_LAG_S]
    need_plan = excess / (2.0 * P[P_PLAN_DEC]) + lag
    need_max = excess / (2.0 * P[P_MAX_DEC]) + lag
    mid_left = pos + off - s
    low_left = low + off - s
    if not (_finite(mid_left) and _finite(low_left)):
        return False
    return bool(mid_left <= need_plan or low_left <= need_max)


@jit_inline
def _tracking(m: int) -> bool:
    return DECODING <= m <= ZONE


@jit_inline
def _pre_brake(m: int) -> bool:
    return m in (DECODING, ACQUIRING, RANGING, ARMED)


@jit_inline
def _ignore(m: int) -> bool:
    return m in (DEPARTING, RELEASED, IGNORING)


@jit_inline
def _ema(prev: float, r: float, step_m: float, length_m: float) -> float:
    """An exponential average over odometer distance: ``prev`` moved toward ``r``
    by the weight of ``step_m`` travelled against ``length_m``; ``r`` if ``prev`` is NaN."""
    if math.isnan(prev):
        return r
    return prev + -math.expm1(-step_m / length_m) * (r - prev)


@jit_inline
def _served_back(k: int, i: int, r: float, s: float, served_pass: Any, P: Any) -> bool:
    """Feed a frame of remembered RSU ``k`` to its smoother (item 32).

    True once, over one smoothing length at least, the smoothed RSSI has risen
    ``SERVED_RISE_DB`` above the maximum the RSU's pass was counted from.
    """
    if math.isnan(served_pass[S_SM, k, i]):
        served_pass[S_START, k, i] = s
    step_m = abs(s - served_pass[S_LAST, k, i])
    sm = _ema(served_pass[S_SM, k, i], r, step_m, P[P_PASS_SMOOTH])
    served_pass[S_SM, k, i] = sm
    served_pass[S_LAST, k, i] = s
    mx = served_pass[S_MAX, k, i]
    warm = abs(s - served_pass[S_START, k, i]) >= P[P_PASS_SMOOTH]
    return warm and _finite(mx) and sm > mx + SERVED_RISE_DB


@jit_inline
def _hold_since(t: float, limited_since: float, togo_m: float, vz: float, max_s: float) -> float:
    """When an odometric hold that covers ``togo_m`` more of a zone counts from.

    The hold lapses ``max_s`` after that (see ``max_limited_s``): at the
    episode's own limit, or later by as long as crossing the rest of the zone
    at the zone speed takes, plus ``HOLD_SLACK_S``; never more than ``max_s``
    from now (session 8's traces on two_rsus: after a fade's crawl of 298 s the
    pass, or the fix of the real peak, came 35-40 m before the zone; the hold,
    counted from the episode's start, lapsed seconds later, and the vehicles
    met the zone at 41-43 km/h).
    """
    lapse = _mx(limited_since + max_s, t + _mx(togo_m, 0.0) / _mx(vz, 0.1) + HOLD_SLACK_S)
    return _mn(lapse, t + max_s) - max_s


@jit_inline
def _superseded(i: int, pass_max_s: Any, near_cap: Any, P: Any) -> bool:
    """A maximum past row ``i``'s near-peak cap supersedes it (the cap was a fade's)."""
    return bool(pass_max_s[i] - P[P_PEAK_OFFSET] > near_cap[i] + 1.0)


@jit_inline
def _peak_behind(i: int, passed_m: Any, near_cap: Any) -> bool:
    """The tracked RSU's RSSI peak is behind row ``i``: its near cap is set, or it is passed."""
    return _finite(passed_m[i]) or _finite(near_cap[i])


@jit_inline
def _limited(m: int) -> bool:
    return m in (BRAKING, ZONE, RELEASING)


@jit_inline
def _switchable(m: int) -> bool:
    # RELEASING: the zone just served is behind; the next may be close.
    return m in (DEPARTING, RELEASED, IGNORING, RELEASING)


@jit_inline
def _holding(m: int) -> bool:
    return m in (BRAKING, ZONE)


@jit_inline
def _ranged(m: int) -> bool:
    return m in (RANGING, ARMED)


@jit_nrt_free
def step_rows(
    # inputs
    t_in: Any,
    v_in: Any,
    s_in: Any,
    frame_in: Any,
    rssi_in: Any,
    zs_kmh_in: Any,
    zl_in: Any,
    zo_in: Any,
    rsu_in: Any,
    decoded_in: Any,
    verified_in: Any,
    served_in: Any,
    exempt_in: Any,
    rssi2_in: Any,
    rsu2_in: Any,
    zs2_in: Any,
    zl2_in: Any,
    zo2_in: Any,
    # state
    mode: Any,
    rsu_id: Any,
    last_time: Any,
    last_frame: Any,
    track_start: Any,
    limited_since: Any,
    limit: Any,
    fallback: Any,
    have_payload: Any,
    zone_speed: Any,
    zone_length: Any,
    zone_offset: Any,
    rsu_pos: Any,
    rsu_sigma: Any,
    rsu_low: Any,
    rsu_high: Any,
    frozen: Any,
    samples: Any,
    pass_smooth: Any,
    pass_last: Any,
    pass_max: Any,
    pass_lag: Any,
    pass_max_s: Any,
    pass_max_ahead: Any,
    pass_low: Any,
    cap_undone: Any,
    approached: Any,
    approached_s: Any,
    near_cap: Any,
    pass_cand: Any,
    passed_m: Any,
    hold_end: Any,
    hold_speed: Any,
    hold_lim: Any,
    hold_since: Any,
    served_ids: Any,
    served_odo: Any,
    served_heard: Any,
    served_pass: Any,
    alt_id: Any,
    alt: Any,
    trend: Any,
    fir_buf: Any,
    fir_count: Any,
    fir_head: Any,
    bx: Any,
    bp: Any,
    bs0: Any,
    blast: Any,
    bllr: Any,
    bsamples: Any,
    bpeak_rssi: Any,
    bpeak_s: Any,
    bpeak_fixed: Any,
    bsmooth: Any,
    bcand: Any,
    brise: Any,
    blag: Any,
    bring_s: Any,
    bring_dbm: Any,
    bring_head: Any,
    bring_last: Any,
    bfloor_m: float,
    # parameters
    P: Any,
    # outputs
    o_prev: Any,
    o_entered: Any,
    o_dist: Any,
    o_sigma: Any,
    o_dir: Any,
) -> None:
    """Advance every row by one tick of the operation protocol (``controller.step``).

    The rules and their reasons are in :mod:`rfbump.ivu.controller`'s docstring;
    this function is their only implementation.
    """
    est = int(P[P_EST])
    fit = est == EST_FIT
    lost = P[P_LOST_S]
    k_sig = P[P_K]
    min_samples = P[P_MIN_SAMPLES]
    release = P[P_RELEASE]
    max_dec = P[P_MAX_DEC]
    taps = fir_buf.shape[1]
    slots = served_ids.shape[0]
    for i in range(mode.shape[0]):
        t = t_in[i]
        s = s_in[i]
        v = _mx(v_in[i], 0.0)
        md = int(mode[i])
        prev = md
        ent = 0
        lt = last_time[i]
        dt = _mx(t - lt, 0.0) if _finite(lt) else 0.0
        last_time[i] = t
        r_i = rssi_in[i]
        dec = bool(decoded_in[i])
        rid_i = rsu_in[i]
        srv_i = bool(served_in[i])
        zs_i = zs_kmh_in[i]
        zl_i = zl_in[i]
        zo_i = zo_in[i]

        # --- which frames count ---------------------------------------------
        heard = bool(frame_in[i]) and _finite(r_i)
        if P[P_SECURED] != 0.0 and dec and not verified_in[i]:
            heard = False
        # RSUs this vehicle was released from: forget them once unheard for
        # ``lost_s`` or far behind, else drop their frames (no re-acquiring).
        mine = False
        mine_odo = math.nan
        mine_k = -1
        for k in range(slots):
            if served_ids[k, i] >= 0 and (
                t - served_heard[k, i] > lost or s - served_odo[k, i] > P[P_SERVED_MEM]
            ):
                served_ids[k, i] = -1
            if served_ids[k, i] >= 0 and served_ids[k, i] == rid_i and heard and dec:
                served_heard[k, i] = t
                mine = True
                mine_odo = served_odo[k, i]
                mine_k = k
        # A pass that was a shadowing maximum's: after an episode (in its hold,
        # released, or listening, within ``switch_hold_m`` of the release), the
        # RSU released from is heard again within ``near_drop_db`` of the
        # maximum its pass was counted from. Behind a yagi its RSSI stays some
        # 20 dB down: the RSU is still ahead, and the episode is reopened in the
        # zone state (session 6's traces on the wet road: a maximum 10 dB above
        # the pole's placed the RSU 140 m early, the pass detector fired there,
        # and the vehicle was released 90 m before the zone).
        if (
            mine
            and md in (RELEASING, RELEASED, LISTENING)
            and rid_i == rsu_id[i]
            and _finite(passed_m[i])
            and s - mine_odo <= P[P_SWITCH_HOLD]
            and _finite(pass_smooth[i])
        ):
            step_m = abs(s - pass_last[i])
            alpha = -math.expm1(-step_m / P[P_PASS_SMOOTH])
            sm_new = pass_smooth[i] + alpha * (r_i - pass_smooth[i])
            if sm_new > pass_max[i] - P[P_NEAR_DROP]:
                if md != RELEASING:
                    limited_since[i] = t
                md = ZONE
                ent |= 1 << ZONE
                passed_m[i] = math.nan
                pass_cand[i] = math.nan
                near_cap[i] = math.nan
                pass_max[i] = -math.inf
                for k in range(slots):
                    if served_ids[k, i] == rid_i:
                        served_ids[k, i] = -1
                mine = False
            else:
                pass_lag[i] = (1.0 - alpha) * (pass_lag[i] + step_m)
                pass_smooth[i] = sm_new
                pass_last[i] = s
        # A pass that was a shadowing maximum's, found later: a remembered RSU,
        # tracked or not, whose smoothed RSSI rises ``SERVED_RISE_DB`` above the
        # maximum its pass was counted from is still ahead. It is tracked again
        # from here in the zone state, as the rule above does (item 32;
        # session 12's trace of a scripted drive past two yagis, 6 dB of
        # shadowing: a maximum 750 m before the first pole, as strong as the
        # model's level 145 m from it, counted a pass there; remembered as
        # served, its frames were dropped while the vehicle tracked the second
        # RSU, and the first zone was met at that RSU's approach speed, 30 km/h).
        back = False
        if mine and srv_i and _served_back(mine_k, i, r_i, s, served_pass, P):
            served_ids[mine_k, i] = -1
            mine = False
            back = True
        heard = heard and not mine
        pay = heard and dec
        other = pay and rsu_id[i] >= 0 and rid_i != rsu_id[i]
        # A second decoded frame of this tick, from another RSU of the served
        # direction (``rsu2_in`` -1: none). The tracked RSU's frame is this
        # tick's frame wherever it came (before braking the engine, like a
        # receiver, puts the strongest first); the other RSU's feeds that RSU's
        # smoother, and becomes this tick's frame if it wins the comparison below.
        r2 = rssi2_in[i]
        id2 = rsu2_in[i]
        zs2 = zs2_in[i]
        zl2 = zl2_in[i]
        zo2 = zo2_in[i]
        if (
            not back
            and rsu_id[i] >= 0
            and id2 == rsu_id[i]
            and _finite(r2)
            and not _switchable(md)
            and (other or not pay)
        ):
            keep = other and srv_i
            r2, r_i = (r_i if keep else math.nan), r2
            id2, rid_i = (rid_i if keep else -1), id2
            zs2, zs_i = zs_i, zs2
            zl2, zl_i = zl_i, zl2
            zo2, zo_i = zo_i, zo2
            srv_i = True
            dec = True
            heard = True
            pay = True
            other = False
        second = (
            not back
            and not other
            and rsu_id[i] >= 0
            and id2 >= 0
            and id2 != rsu_id[i]
            and _finite(r2)
            and not (pay and id2 == rid_i)
        )
        back2 = False
        if second:
            for k in range(slots):
                if served_ids[k, i] == id2:
                    served_heard[k, i] = t
                    second = False
                    if _served_back(k, i, r2, s, served_pass, P):
                        served_ids[k, i] = -1
                        back = True
                        back2 = True
        stronger = False
        if second or (other and srv_i):
            rr = r2 if second else r_i
            ra = id2 if second else rid_i
            # The other RSU's smoother (restarted for a new RSU, or after ``lost_s``
            # unheard and one smoothing length driven).
            stale = t - alt[A_T, i] > lost and abs(s - alt[A_S, i]) > P[P_SWITCH_SMOOTH]
            if alt_id[i] != ra or stale:
                alt_id[i] = ra
                alt[A_SM, i] = rr
                alt[A_N, i] = 0.0
                alt[A_PSM, i] = rr
                alt[A_PLAG, i] = 0.0
                alt[A_PMAX, i] = -math.inf
                alt[A_PMAX_S, i] = math.nan
                alt[A_P0, i] = s
            else:
                step_a = abs(s - alt[A_S, i])
                alt[A_SM, i] = _ema(alt[A_SM, i], rr, step_a, P[P_SWITCH_SMOOTH])
                # The pass detector's smoother, run on the other RSU (item 31).
                alpha_a = -math.expm1(-step_a / P[P_PASS_SMOOTH])
                alt[A_PSM, i] += alpha_a * (rr - alt[A_PSM, i])
                alt[A_PLAG, i] = (1.0 - alpha_a) * (alt[A_PLAG, i] + step_a)
                if abs(s - alt[A_P0, i]) >= P[P_PASS_SMOOTH] and alt[A_PSM, i] > alt[A_PMAX, i]:
                    alt[A_PMAX, i] = alt[A_PSM, i]
                    alt[A_PMAX_S, i] = s - alt[A_PLAG, i]
            alt[A_S, i] = s
            alt[A_T, i] = t
            alt[A_N, i] += 1.0
            # Not once the tracked RSU's peak is behind (its near cap set, or
            # passed): a yagi's RSSI falls before its pole, where the next
            # RSU's may rise above it.
            gap_db = alt[A_SM, i] - alt[A_OWN, i]
            n_alt = alt[A_N, i]
            stronger = not _peak_behind(i, passed_m, near_cap) and (
                (n_alt >= P[P_SWITCH_N] and gap_db > P[P_SWITCH_DB])
                or (n_alt >= SWITCH_FAST_FRAMES and gap_db > SWITCH_FAST_FACTOR * P[P_SWITCH_DB])
            )
        holding_switch = stronger and _holding(md) and P[P_TWO_STAGE] != 0.0 and not fallback[i]
        if back2 or (
            second and ((stronger and (_pre_brake(md) or holding_switch)) or md == RELEASING)
        ):
            # The second frame wins (in RELEASING, as a first frame from another
            # RSU would; or a remembered RSU's, item 32): it is this tick's frame.
            r_i = r2
            rid_i = id2
            zs_i = zs2
            zl_i = zl2
            zo_i = zo2
            srv_i = True
            dec = True
            heard = True
            pay = True
            other = rid_i != rsu_id[i]
        switch = back or (other and _switchable(md))
        if other and srv_i:
            if stronger and _pre_brake(md):
                switch = True
            # In the first of two stages (braking, or in a zone before the
            # tracked RSU's peak: its near cap not set, or undone), a stronger
            # RSU is the nearer one: track it, and let the odometric hold keep
            # the limit where it is over ``switch_hold_m`` while its track
            # starts. At whatever the limit is (session 7: waiting for the
            # approach speed, a vehicle whose fade cap had just been undone
            # switched past the nearer RSU's pole and met its zone at 30 km/h).
            if holding_switch:
                switch = True
                hl = hold_lim[i]
                hold_lim[i] = _fmin(hl, limit[i])
                hold_speed[i] = _fmin(hold_speed[i] if _finite(hl) else math.inf, limit[i])
                hold_end[i] = _fmax(hold_end[i] if _finite(hl) else -math.inf, s + P[P_SWITCH_HOLD])
                if not _finite(hl):
                    hold_since[i] = limited_since[i]
        if switch:
            # A switch away from a track with an approach call: should the
            # tracker come back to that RSU, the vehicle is known to have
            # been approaching it (item 27, below).
            if _ranged(md):
                approached[i] = rsu_id[i]
                approached_s[i] = s
            md = LISTENING
            ent |= 1 << LISTENING
        if other and not switch:
            heard = False
        pay = pay and heard
        if heard:
            last_frame[i] = t
        since = t - last_frame[i]

        # --- exempt vehicles are never limited --------------------------------
        ex = bool(exempt_in[i])
        if ex and md != EXEMPT:
            md = EXEMPT
            ent |= 1 << EXEMPT
        if not ex and md == EXEMPT:
            md = LISTENING
            ent |= 1 << LISTENING

        # --- losing an RSU before braking, or leaving an ignored one behind -----
        if (_ignore(md) or _pre_brake(md)) and since > lost:
            md = LISTENING
            ent |= 1 << LISTENING

        # --- a new track --------------------------------------------------------
        if heard and md == LISTENING:
            # A new track of an RSU whose frames, heard while the vehicle was held
            # for another, rose strong into a maximum and fell ``near_hold_db``
            # below it: the vehicle may have passed that pole, and be behind its
            # yagi now, with the zone still ahead. The running odometric hold
            # covers that zone too (item 31; session 11's
            # trace of two_rsus' run 8 in the million sweep: held for the first
            # RSU until its frames stopped, 31 m past the second pole; the hold
            # ended 7 m before the second zone, met at 18 km/h, while the new
            # track read the falling RSSI as an RSU 600 m ahead).
            if (
                pay
                and _finite(hold_lim[i])
                and s < hold_end[i]
                and alt_id[i] == rid_i
                and alt[A_PMAX, i] >= P[P_A] - 10.0 * P[P_N] * math.log10(PASSED_LEVEL_M)
                and alt[A_PMAX_S, i] - alt[A_P0, i] >= PASSED_RISE_M
                and alt[A_PSM, i] <= alt[A_PMAX, i] - P[P_NEAR_HOLD]
            ):
                # Where the pole is on the maximum's plateau is uncertain (this one
                # came 70 m before the pole), but a pole behind is behind the
                # vehicle: the zone ends no later than ``zone_offset_m`` plus the
                # zone's length from here. A pole still ahead is the new track's.
                alt_pole = _fmax(alt[A_PMAX_S, i] - P[P_PEAK_OFFSET] + k_sig * P[P_PEAK_SIGMA], s)
                alt_end = alt_pole + zo_i + zl_i
                if s < alt_end:
                    hold_end[i] = _fmax(hold_end[i], alt_end)
                    vz_alt = _clip(zs_i / 3.6, P[P_MIN_VZ], P[P_MAX_VZ])
                    hold_speed[i] = _fmin(hold_speed[i], vz_alt)
                    since_new = _hold_since(
                        t, limited_since[i], alt_end - s, hold_speed[i], P[P_MAX_LIMITED]
                    )
                    hold_since[i] = _fmax(hold_since[i], since_new)
            fir_reset(i, fir_buf, fir_count, fir_head)
            bank_reset(
                i, bsamples, bllr, bpeak_rssi, bpeak_fixed, bcand, brise, bring_s, bring_last
            )
            samples[i] = 0
            for k in range(trend.shape[0]):
                trend[k, i] = 0.0
            track_start[i] = t
            rsu_id[i] = rid_i if pay else -1
            have_payload[i] = False
            fallback[i] = False
            frozen[i] = False
            rsu_pos[i] = math.nan
            limit[i] = release
            rsu_sigma[i] = math.nan
            rsu_low[i] = math.nan
            rsu_high[i] = math.nan
            pass_max[i] = -math.inf
            pass_smooth[i] = math.nan
            pass_lag[i] = 0.0
            pass_max_s[i] = math.nan
            pass_max_ahead[i] = math.inf
            pass_low[i] = math.inf
            cap_undone[i] = math.nan
            near_cap[i] = math.nan
            pass_cand[i] = math.nan
            passed_m[i] = math.nan
            alt_id[i] = -1
            alt[A_N, i] = 0.0
            alt[A_OWN, i] = math.nan
            md = DECODING
            ent |= 1 << DECODING
            if back:
                limited_since[i] = t
                md = ZONE
                ent |= 1 << ZONE

        # --- samples of the tracked RSU -------------------------------------------
        proc = heard and _tracking(md)
        fir = math.nan
        if proc:
            fir_push(i, r_i, fir_buf, fir_count, fir_head)
            fir = fir_output(i, fir_buf, fir_count)
            alt[A_OWN, i] = _ema(alt[A_OWN, i], r_i, abs(s - alt[A_OWN_S, i]), P[P_SWITCH_SMOOTH])
            alt[A_OWN_S, i] = s
            samples[i] += 1
            lam = P[P_LAMBDA]
            tt = t - track_start[i]
            for k in range(5):
                trend[k, i] *= lam
            trend[0, i] += 1.0
            trend[1, i] += tt
            trend[2, i] += fir
            trend[3, i] += tt * tt
            trend[4, i] += tt * fir
            # The bank runs for every estimator: its distance-smoothed RSSI
            # also feeds the pass detector.
            bank_update(
                i, s, r_i, bx, bp, bs0, blast, bllr, bsamples, bpeak_rssi, bpeak_s, bpeak_fixed,
                bsmooth, bcand, brise, blag, bring_s, bring_dbm, bring_head, bring_last, P,
            )  # fmt: skip
            # Pass detector: the smoothed RSSI stays ``pass_drop_db`` below its
            # maximum for ``pass_confirm_m`` (the odometer then marks a point past the pole).
            prev_sm = pass_smooth[i]
            step_m = abs(s - pass_last[i])
            alpha = -math.expm1(-step_m / P[P_PASS_SMOOTH])
            first = math.isnan(prev_sm)
            sm = r_i if first else prev_sm + alpha * (r_i - prev_sm)
            lag = 0.0 if first else (1.0 - alpha) * (pass_lag[i] + step_m)
            pass_smooth[i] = sm
            pass_lag[i] = lag
            pass_last[i] = s
            # The smoother starts at the track's first frame: its maximum counts
            # only once it has averaged over one smoothing length of the track
            # (H17's trace: the strong first frame of a track begun 100-180 m
            # before the next RSU stood as the maximum, with no estimate of
            # where the RSU was, so no near-peak cap was ever set and the
            # vehicle crossed that zone at the approach speed).
            # Its first maximum, like a first frame, carries no estimate of where
            # the RSU was: a departing track's RSSI only falls from there, and
            # must set no near-peak hold or cap.
            warm = abs(s - bs0[i]) >= P[P_PASS_SMOOTH]
            first_max = warm and pass_max[i] == -math.inf
            higher = warm and sm > pass_max[i]
            mx = _mx(pass_max[i], sm) if warm else pass_max[i]
            pass_max[i] = mx
            if higher:
                pass_max_s[i] = s - lag
                known = _finite(rsu_pos[i]) and not first_max
                pass_max_ahead[i] = rsu_pos[i] - s if known else math.inf
                # A new maximum shows an earlier cap was a shadowing maximum:
                # drop it (not while limited: the braking target never recedes).
                if not _holding(md):
                    near_cap[i] = math.nan
            elif pass_max_ahead[i] == math.inf and _holding(md) and _finite(rsu_pos[i]):
                # A first maximum still standing once an episode runs for this
                # RSU: where the estimate puts the RSU now, from that maximum
                # (session 6's traces: a track begun 140 m before the second of
                # two RSUs peaked in its first metres; with no window on it no
                # cap was ever set, and the estimate receded past the pole).
                pass_max_ahead[i] = rsu_pos[i] - pass_max_s[i]
            enough = bsamples[i] >= min_samples
            pass_low[i] = sm if higher else _mn(pass_low[i], sm)
            # A cap whose maximum the smoothed RSSI comes back to, after falling
            # ``NEAR_DEEP_DB`` deeper than ``near_drop_db`` below it, was a fade's:
            # past the pole, behind the yagi, the RSSI stays down. Only past the
            # zone that cap implies: nearer, the nulls of a ground reflection
            # around the pole come and go as deep (traced on the wet road),
            # and the zone may be a few metres ahead. The cap is undone (the
            # approach speed is allowed again, below); another undo waits for
            # another dip as deep. The maximum stays: counted from a lower one,
            # the reopening rule above braked vehicles past the zone on the
            # wet road (session 7's traces of two_rsus: a shadowing maximum
            # 700 m before the pole capped the RSU there; the vehicle crawled at
            # 6 km/h for the 300 s limit, was released 150 m before the zone
            # and met it at 64-73 km/h).
            if (
                _finite(near_cap[i])
                and math.isnan(passed_m[i])
                and md in (BRAKING, ZONE)
                and pass_low[i] <= mx - P[P_NEAR_DROP] - NEAR_DEEP_DB
                and sm > mx - P[P_NEAR_DROP]
                and s >= near_cap[i] + zone_offset[i] + zone_length[i]
            ):
                near_cap[i] = math.nan
                pass_low[i] = sm
                cap_undone[i] = pass_max_s[i]
            deep = (
                _holding(md)
                and P[P_TWO_STAGE] != 0.0
                and limit[i] <= P[P_APP_SPEED] + 1e-9
                and sm <= mx - P[P_NEAR_DROP] - NEAR_DEEP_DB
            )
            near = pass_max_ahead[i] <= P[P_NEAR_WINDOW] or deep
            # The maximum of an undone cap sets it again only after a dip as
            # deep as the one that undid it (session 8's trace on two_rsus: the
            # smoothed RSSI hovering at near_drop_db under that maximum undid
            # and set the cap tick by tick; the vehicle crawled at 6 km/h 600 m
            # before the pole until the 300 s limit released it, and met the
            # zone at 88 km/h).
            again = pass_max_s[i] == cap_undone[i]
            if again and sm > mx - P[P_NEAR_DROP] - NEAR_DEEP_DB:
                near = False
            if sm <= mx - P[P_NEAR_DROP] and enough and near:
                # The cap is the peak's position (corrected by the site's peak
                # offset); the median and the near bound are capped at it and
                # 2 sigma before it.
                near_cap[i] = _fmin(near_cap[i], pass_max_s[i] - P[P_PEAK_OFFSET])
            low_now = sm <= mx - P[P_PASS_DROP] and enough
            if low_now:
                if math.isnan(pass_cand[i]):
                    pass_cand[i] = s
                if s - pass_cand[i] >= P[P_PASS_CONFIRM] and math.isnan(passed_m[i]):
                    passed_m[i] = s
            else:
                pass_cand[i] = math.nan

        # --- payload ------------------------------------------------------------
        pay_ok = (
            pay
            and _finite(zs_i)
            and _finite(zl_i)
            and _finite(zo_i)
            and zl_i >= 0.0
            and zo_i >= 0.0
            and _tracking(md)
        )
        if pay_ok:
            zone_speed[i] = _clip(zs_i / 3.6, P[P_MIN_VZ], P[P_MAX_VZ])
            zone_length[i] = zl_i
            zone_offset[i] = zo_i
            rsu_id[i] = rid_i
            have_payload[i] = True
            fallback[i] = False
            if not srv_i:
                if _pre_brake(md):
                    md = IGNORING
                    ent |= 1 << IGNORING
                if _holding(md):
                    md = RELEASING
                    ent |= 1 << RELEASING
            if md == DECODING:
                md = ACQUIRING
                ent |= 1 << ACQUIRING

        # --- direction ------------------------------------------------------------
        # ``confident``: the test says approach; ``depart``: it says departure.
        # With a decoded payload for this carriageway the vehicle is taken to
        # be approaching unless the test says departure.
        if fit:
            confident = bllr[i] > P[P_DIR_LLR]
            depart = bllr[i] < -P[P_DIR_LLR]
            direction = bank_direction(i, P[P_DIR_LLR], bx, bs0, blast, bllr, bsamples, bpeak_fixed)
        else:
            w = trend[0, i]
            ts = trend[1, i]
            fs = trend[2, i]
            tts = trend[3, i]
            tfs = trend[4, i]
            den = w * tts - ts * ts
            slope = (w * tfs - ts * fs) / den if den > 1e-12 else 0.0
            enough = samples[i] >= min_samples
            confident = enough and slope > 0.0
            depart = enough and slope < 0.0
            direction = 1 if confident else (-1 if depart else 0)

        acq = md == ACQUIRING
        decide = acq and samples[i] >= min_samples
        elapsed = t - track_start[i]
        if P[P_EARLY] != 0.0 and fit:
            # Only the likelihood test has a confidence to stop early on; the
            # FIR trend waits for the whole acquisition window, as in the paper.
            decide = decide and (elapsed >= P[P_ACQ_S] or confident or depart)
        else:
            decide = decide and elapsed >= P[P_ACQ_S]
        if decide:
            md = DEPARTING if depart else RANGING
            ent |= 1 << md
        # After an approach call (once ARMED), a served-direction payload's zone
        # lies past the RSU: a falling RSSI (a yagi's falls before its pole) is
        # no departure until the late bound of the zone's end is behind.
        late_end = rsu_high[i] + zone_offset[i] + zone_length[i]
        zone_ahead = have_payload[i] and not (s >= late_end) and md == ARMED
        if _ranged(md) and depart and not zone_ahead:
            md = DEPARTING
            ent |= 1 << DEPARTING
        # A departure called on a served-direction RSU heard strong (its smoothed
        # maximum at the site model's level ``PASSED_LEVEL_M`` from the pole, or
        # above) is a pass of its pole, not a vehicle leaving it: the zone lies
        # ``zone_offset_m`` past the pole. Traced on two_rsus (session 8): an
        # acquisition restarted 120-150 m before a pole by a switch between the
        # two RSUs ended past it and called a departure; the tracker moved on and
        # the zone, 50-60 m ahead, was met at 83-92 km/h. The pole is placed at
        # the maximum (corrected by the site's peak offset) and the episode goes
        # on as one whose RSU was passed there. The maximum must have come
        # ``PASSED_RISE_M`` into the track (a track begun past a pole starts at
        # its maximum), unless the vehicle is known to have been approaching
        # this RSU: a switch had ended a track of it with an approach call,
        # ``APPROACHED_M`` or less before this track began (item 27; session
        # 10's trace of two_rsus seed 101: a 3 dB shadowing dip 170 m before
        # the first pole switched the tracker to the second RSU, a strong
        # frame 86 m before the pole switched it back, the new track peaked
        # 12 m in and called a departure 12 m past the pole; the zone was met
        # at 78 km/h, never braked for).
        if (
            md == DEPARTING
            and (ent & (1 << DEPARTING)) != 0
            and have_payload[i]
            and _finite(pass_max[i])
            and pass_max[i] >= P[P_A] - 10.0 * P[P_N] * math.log10(PASSED_LEVEL_M)
            and (
                pass_max_s[i] - bs0[i] >= PASSED_RISE_M
                or (rsu_id[i] == approached[i] and bs0[i] - approached_s[i] <= APPROACHED_M)
            )
        ):
            pole = pass_max_s[i] - P[P_PEAK_OFFSET]
            if s < pole + zone_offset[i] + zone_length[i]:
                md = RANGING
                ent = (ent & ~(1 << DEPARTING)) | (1 << RANGING)
                passed_m[i] = _fmin(passed_m[i], pole + P[P_PASS_CREDIT])
                near_cap[i] = _fmin(near_cap[i], pole)
        # A departure call is revoked if the evidence swings to a confident approach.
        if fit and md == DEPARTING and confident and have_payload[i]:
            md = RANGING
            ent |= 1 << RANGING

        # --- ranging: where is the RSU on the odometer axis -----------------------
        updating = _tracking(md) and not frozen[i]
        prev_pos = rsu_pos[i]
        prev_low = rsu_low[i]
        prev_high = rsu_high[i]
        if fit:
            if updating:
                rsu_pos[i], rsu_sigma[i], rsu_low[i], rsu_high[i] = bank_position(
                    i, k_sig, bfloor_m, bx, bp, bs0, bsamples, bpeak_fixed
                )
        elif est == EST_INVERSION:
            if updating and proc and _finite(fir):
                n_exp = P[P_N]
                d = 10.0 ** ((P[P_A] - fir) / (10.0 * n_exp))
                along = math.sqrt(_mx(d * d - P[P_H] ** 2, 0.0))
                sig_db = P[P_SIGMA_DB] / math.sqrt(taps)
                new_sig = d * LN10 / (10.0 * n_exp) * sig_db
                # Keep the most precise inversion so far (the error grows with
                # the distance, so this is the closest approach; it also stops
                # a passed RSU from seeming to move ahead with the vehicle).
                if not (rsu_sigma[i] <= new_sig):
                    rsu_pos[i] = s + along
                    rsu_sigma[i] = new_sig
                    rsu_low[i] = rsu_pos[i] - k_sig * new_sig
                    rsu_high[i] = rsu_pos[i] + k_sig * new_sig
        elif updating and proc and fir >= P[P_REF_DBM]:  # threshold
            rsu_pos[i] = s + P[P_REF_DIST]
            rsu_sigma[i] = 0.0
            rsu_low[i] = rsu_pos[i]
            rsu_high[i] = rsu_pos[i]
            frozen[i] = True
        # The near-peak cap (on the median and the near bound, not on the late
        # bound: the release waits for the pass detector).
        if pass_smooth[i] <= pass_max[i] - P[P_NEAR_HOLD] and pass_max_ahead[i] <= P[P_NEAR_WINDOW]:
            rsu_pos[i] = _fmin(prev_pos, rsu_pos[i])
            rsu_low[i] = _fmin(prev_low, rsu_low[i])
        # Once the RSU is known to be passed, the late bound stops receding too
        # (the filter reads the falling RSSI behind a yagi as an RSU still
        # ahead, and a crawling vehicle's release would recede with it).
        if not math.isnan(passed_m[i]):
            rsu_high[i] = _fmin(prev_high, rsu_high[i])
        # The near bound also covers how late the site's survey found a cap
        # can fall (``peak_late_m``; session 9's traces: caps 29-45 m past the
        # pole, the near bound 16-23 m before them, and the zone met at
        # 13-30 km/h). The release keeps counting from ``k_sigma`` sigmas
        # past the cap: a late cap releases late, which is safe.
        cap = near_cap[i]
        rsu_pos[i] = _fmin(rsu_pos[i], cap + 2.0 * P[P_PEAK_SIGMA])
        rsu_low[i] = _fmin(rsu_low[i], cap - _mx(k_sig * P[P_PEAK_SIGMA], P[P_PEAK_LATE]))
        if md == RANGING and rsu_sigma[i] <= P[P_ARM_SIGMA]:
            md = ARMED
            ent |= 1 << ARMED

        # --- braking point ----------------------------------------------------------
        # Either starts braking: the median estimate leaves just the planning
        # deceleration's distance, or the k-sigma near bound just the maximum's.
        ready = (_ranged(md) or (acq and not depart)) and have_payload[i]
        ready = ready and samples[i] >= min_samples
        # Once the RSU is known to be passed, it is no farther than that point;
        # and past the zone that the pass implies (as the release counts it, the
        # pass point less its credit) no braking starts: the zone is behind
        # (session 9's trace in the highway's traffic: a vehicle queued through
        # the zone at 6 km/h, never limited, its pass 104 m past the pole; when
        # the queue moved on 175 m past the pole, the zone counted from the pass
        # point itself lay just ahead, and it was braked 80 m past the zone; held
        # from that, the first stage's trigger braked it 230 m past the pole).
        behind = s >= passed_m[i] - P[P_PASS_CREDIT] + zone_offset[i] + zone_length[i]
        # ... nor past the late end of the zone that the RSSI's maximum implies,
        # once the pass is counted (item 30; session 11's trace in the highway's
        # traffic: queued through the zone, never limited, the pass 124 m past
        # the pole and 172 m past the maximum; braked 74 m past the zone).
        if _finite(passed_m[i]) and _finite(pass_max_s[i]):
            late_end = pass_max_s[i] - P[P_PEAK_OFFSET] + k_sig * P[P_PEAK_SIGMA]
            behind = behind or s >= late_end + zone_offset[i] + zone_length[i]
        trig = (
            ready
            and not behind
            and _brake_now(
                _fmin(rsu_pos[i], passed_m[i]),
                _fmin(rsu_low[i], passed_m[i]),
                zone_offset[i],
                zone_speed[i],
                s,
                v,
                P,
            )
        )
        # Still held at a zone speed by the odometric hold of the zone just
        # served, a ranged track of the next RSU starts its episode now, at the
        # held limit (H16's trace: a crawling vehicle's estimate recedes past
        # the next pole; braking only once the hold lifted was a braking past
        # the zone it had crossed under the hold).
        # Only on a confident approach call, or an undecided one whose
        # estimate has narrowed to ``approach_sigma_m`` (session 6: at walking
        # speed 150 m before the next pole the direction test stays near zero;
        # waiting for it, the hold lifted and the vehicle met that zone at
        # 80 km/h): the RSU just served, re-acquired behind its yagi once its
        # memory lapsed, must not start one (its estimate, some 1 km ahead
        # with a sigma of 500 m, does not narrow).
        if (
            not trig
            and ready
            and _ranged(md)
            and (direction == 1 or (direction == 0 and rsu_sigma[i] <= P[P_APP_SIGMA]))
            and _finite(hold_lim[i])
            and s < hold_end[i]
        ):
            trig = True
        # The first of two stages: down to the approach speed, planned on a wide bound.
        two = P[P_TWO_STAGE] != 0.0
        # Armed, or ranged with a confident approach call and an estimate that
        # has narrowed to ``approach_sigma_m`` (one that never arms before the
        # pole must not reach it at the free speed).
        staged = md == ARMED or (
            md == RANGING and direction == 1 and rsu_sigma[i] <= P[P_APP_SIGMA]
        )
        if two and not trig and staged and ready and not behind and v > P[P_APP_SPEED]:
            wide = _fmin(rsu_low[i] - P[P_APP_DK] * rsu_sigma[i], passed_m[i])
            trig = _brake_now(
                wide - P[P_APP_HOLD], wide - P[P_APP_HOLD], zone_offset[i], P[P_APP_SPEED], s, v, P
            )
        # Fallback: the payload never decoded, but the RSSI says an RSU is near and ahead.
        if (
            P[P_FALLBACK] != 0.0
            and md == DECODING
            and not have_payload[i]
            and bllr[i] > P[P_DIR_LLR]
            and bpeak_rssi[i] >= P[P_REF_DBM] - P[P_FB_MARGIN]
        ):
            fpos, fsig, flow, fhigh = bank_position(
                i, k_sig, bfloor_m, bx, bp, bs0, bsamples, bpeak_fixed
            )
            if _brake_now(fpos, flow, P[P_FB_OFF], P[P_FB_VZ], s, v, P):
                fallback[i] = True
                zone_speed[i] = P[P_FB_VZ]
                zone_length[i] = P[P_FB_LEN]
                zone_offset[i] = P[P_FB_OFF]
                rsu_pos[i] = fpos
                rsu_sigma[i] = fsig
                rsu_low[i] = flow
                rsu_high[i] = fhigh
                trig = True
        if trig:
            limited_since[i] = t
            md = BRAKING
            ent |= 1 << BRAKING

        # --- limited episodes: braking, zone, timeouts ------------------------------
        vz = zone_speed[i]
        zone_mid = rsu_pos[i] + zone_offset[i]
        zone_start = rsu_low[i] + zone_offset[i]
        wide_start = zone_start - P[P_APP_DK] * rsu_sigma[i]
        zone_end = rsu_high[i] + zone_offset[i] + zone_length[i]
        limited = _holding(md)
        # Once braking, a falling RSSI is not a departure: the episode ends only
        # past the zone by odometry, or by the timeouts.
        timed_out = limited and (since > P[P_BEACON_TO] or t - limited_since[i] > P[P_MAX_LIMITED])
        if timed_out:
            md = RELEASING
            ent |= 1 << RELEASING
            # Timed out with the near-peak fix's zone still ahead, the zone is
            # held by odometry to that zone's late end (see ``_hold_since``).
            # A maximum past the cap that superseded it (the cap was a fade's,
            # item 12) counts instead: its zone is the later one (item 28;
            # session 10's trace of the highway, run 0 of the million sweep: a
            # fade's cap 600 m early held 6 km/h; the pole's own maximum came
            # 25 s before the 300 s limit, which released the vehicle 6 m
            # before the zone, met at 17 km/h).
            cap = near_cap[i]
            if _superseded(i, pass_max_s, near_cap, P):
                cap = pass_max_s[i] - P[P_PEAK_OFFSET]
            cap_end = cap + k_sig * P[P_PEAK_SIGMA] + zone_offset[i] + zone_length[i]
            if _finite(cap) and math.isnan(hold_lim[i]) and s < cap_end:
                hold_end[i] = cap_end
                hold_speed[i] = vz
                hold_lim[i] = limit[i]
                hold_since[i] = _hold_since(t, limited_since[i], cap_end - s, vz, P[P_MAX_LIMITED])
        # Frames that stop for ``lost_s`` after the pass detector saw a maximum
        # (behind the yagi, out of its beam) also mark the RSU as passed.
        if limited and math.isnan(passed_m[i]) and since > lost and _finite(pass_max[i]):
            passed_m[i] = s
        passed = passed_m[i] - P[P_PASS_CREDIT]
        zone_start = _fmin(zone_start, passed + zone_offset[i])
        wide_start = _fmin(wide_start, passed + zone_offset[i])
        if _finite(passed):
            # With the RSU passed and its peak fixed, the late bound is no later
            # than that fix's: the EKF's late bound, frozen at the pass, had
            # receded with a crawling vehicle (the traced false brakings of the
            # session-5 sweep: a 6 km/h hold 150-200 m past the first zone, the
            # vehicle released toward the second zone too late to brake for it).
            late = zone_end
            if _finite(near_cap[i]):
                fix_end = near_cap[i] + k_sig * P[P_PEAK_SIGMA] + zone_offset[i] + zone_length[i]
                late = _fmin(late, fix_end)
            release_at = _fmax(late, passed + zone_offset[i] + zone_length[i])
        else:
            release_at = math.inf
        if md == BRAKING and s >= zone_start:
            md = ZONE
            ent |= 1 << ZONE
        rel = md == ZONE and s >= release_at
        if rel:
            md = RELEASING
            ent |= 1 << RELEASING
        # In the zone with the RSU passed, the rest of the episode is odometry
        # alone: hand it to the odometric hold and free the tracker.
        # A hold still running (a switch's, item 8) is extended, not waited for
        # (session 7's trace on two_rsus: the tracker, kept on the RSU passed
        # until the switch's hold ended, took the next RSU 120 m before its
        # pole, too late to range it before the pole, and that zone was met at
        # 92 km/h; session 8's: held 130 m past the zone, the next track began
        # at that RSU's peak and called a departure, its zone met at 49 km/h).
        handover = md == ZONE and _finite(release_at)
        if handover:
            hl = hold_lim[i]
            if _finite(hl):
                hold_end[i] = _fmax(hold_end[i], release_at)
                hold_speed[i] = _fmin(hold_speed[i], vz)
                hold_lim[i] = _fmin(hl, limit[i])
            else:
                hold_end[i] = release_at
                hold_speed[i] = vz
                hold_lim[i] = limit[i]
            hold_since[i] = _hold_since(t, limited_since[i], hold_end[i] - s, vz, P[P_MAX_LIMITED])
            md = RELEASING
            ent |= 1 << RELEASING
        # Remember the RSU released from, so that its back lobe is not re-acquired;
        # after a timeout too once its peak is behind (H16's trace: re-acquired
        # at its pole, its falling RSSI read as an RSU far ahead, it braked the
        # vehicle past the zone). Timed out before the peak, the RSU may still
        # be tracked again and its zone served.
        peak_behind = _peak_behind(i, passed_m, near_cap)
        if (rel or handover or (timed_out and peak_behind)) and rsu_id[i] >= 0:
            for k in range(slots - 1, 0, -1):
                served_ids[k, i] = served_ids[k - 1, i]
                served_odo[k, i] = served_odo[k - 1, i]
                served_heard[k, i] = served_heard[k - 1, i]
                for row in range(SERVED_ROWS):
                    served_pass[row, k, i] = served_pass[row, k - 1, i]
            served_ids[0, i] = rsu_id[i]
            served_odo[0, i] = s
            served_heard[0, i] = t
            served_pass[S_MAX, 0, i] = pass_max[i]
            served_pass[S_SM, 0, i] = math.nan
            served_pass[S_LAST, 0, i] = s
            served_pass[S_START, 0, i] = s

        lim = limit[i]
        floor = _mn(lim, v) - max_dec * dt
        if md in (BRAKING, ZONE):
            plan = _profile(zone_mid - s, vz, P[P_PLAN_DEC])
            # The hard profile leads by the limiter's lag (the vehicle's speed
            # follows the limit ``limiter_lag_s`` late: a profile ending at the
            # zone's near bound reached it 4 m into the zone from 30 km/h) and
            # ends ``zone_margin_m`` before that bound.
            hard = _profile(zone_start - P[P_ZONE_MARGIN] - s - v * P[P_LAG_S], vz, max_dec)
            target = vz if md == ZONE else _mn(plan, hard)
            ceiling = lim
            if two and not fallback[i]:
                va = P[P_APP_SPEED]
                approach = _profile(wide_start - P[P_APP_HOLD] - s, va, P[P_PLAN_DEC])
                target = _mn(target, approach)
                # Before the RSU's RSSI peak (frames still coming, the smoothed
                # RSSI within ``near_drop_db`` of its maximum, no pass) the
                # zone, starting at least ``approach_hold_m`` past the RSU,
                # cannot have begun: the approach speed is allowed, the limit
                # rising back to it if an early estimate had lowered it.
                # A near-peak cap set while limited stays (the braking target never
                # recedes), but once the RSSI has passed that maximum, the cap was
                # a fade's: the approach speed is allowed again (traced on the
                # highway: a cap 600 m early held 6 km/h until the 300 s cap
                # released the vehicle 45 m before the zone, at 47 km/h).
                # Inside the estimate's zone, once the direction test calls the
                # RSU passed or departing, a rising RSSI no longer proves the
                # pole ahead: no higher than ``zone_lift_mps``
                # (item 29: on the two-ray wet road the RSSI rose to new maxima
                # up to 46 m past the pole, a truck allowed the approach speed
                # met the zone at 19 km/h; on the highway a maximum 9 m before
                # the pole left the first stage's bound 6 m late, 14 km/h).
                superseded = _superseded(i, pass_max_s, near_cap, P)
                if (
                    math.isnan(passed_m[i])
                    and (math.isnan(near_cap[i]) or superseded)
                    and since <= P[P_APP_GAP]
                    and pass_smooth[i] > pass_max[i] - P[P_NEAR_DROP]
                    and zone_offset[i] >= P[P_APP_HOLD]
                ):
                    lift = va if (md == BRAKING or direction >= 0) else _mn(va, P[P_ZONE_LIFT])
                    target = _mx(target, lift)
                    ceiling = _mx(lim, _mn(lim + P[P_REL_ACC] * dt, lift))
                # The first stage goes no further past a maximum near the
                # estimate than the hard profile allows for the zone that
                # maximum would start, were it the peak: where the yagi stands
                # well off the lane the RSSI hardly falls past the pole, and
                # the 8 dB drop came 80 m on, at the zone (traced on the
                # highway, 9 m off the lane: the zone met at 28-30 km/h). A new
                # maximum moves that zone on and lifts the limit again. The
                # window is ``bound_window_m``, wider than the cap's: a
                # shadowed pole makes the filter read the RSSI as far, and the
                # last maximum 80-125 m before the pole stood 158-174 m before
                # the estimate (session 10's traces; zone met at 24-30 km/h).
                # Beyond the cap's window, not a maximum whose cap was undone:
                # that one was a fade's (all maxima within it, as before: a
                # scripted drive past two RSUs met the second zone at 22 km/h
                # when the limit was let up under an undone cap's maximum).
                wide = pass_max_ahead[i] > P[P_NEAR_WINDOW]
                if (
                    math.isnan(passed_m[i])
                    and pass_max_ahead[i] <= P[P_BOUND_WINDOW]
                    and not (wide and pass_max_s[i] == cap_undone[i])
                    and pass_smooth[i] <= pass_max[i] - P[P_NEAR_HOLD]
                ):
                    peak_zone = pass_max_s[i] - P[P_PEAK_OFFSET] + zone_offset[i]
                    togo = peak_zone - P[P_ZONE_MARGIN] - s - v * P[P_LAG_S]
                    target = _mn(target, _profile(togo, vz, max_dec))
            new = _mx(_mx(_mn(ceiling, target), floor), vz)
            lim = _mn(new, ceiling)
        if md == RELEASING:
            lim = _mn(lim + P[P_REL_ACC] * dt, release)
            if lim >= release:
                md = RELEASED
                ent |= 1 << RELEASED
        if not _limited(md):
            lim = release
        # The odometric hold: the zone speed until ``hold_end_m``, then a ramp up.
        hl = hold_lim[i]
        if _finite(hl):
            if s < hold_end[i] and t - hold_since[i] <= P[P_MAX_LIMITED]:
                hl = _mx(_mn(hl, hold_speed[i]), _mn(hl, v) - max_dec * dt)
            else:
                hl = hl + P[P_REL_ACC] * dt
            lim = _mn(lim, hl)
            if hl >= release:
                hl = math.nan
                hold_end[i] = math.nan
            hold_lim[i] = hl
        limit[i] = lim
        mode[i] = md

        # --- outputs ------------------------------------------------------------------
        o_prev[i] = prev
        o_entered[i] = ent
        if _finite(rsu_pos[i]):
            o_dist[i] = rsu_pos[i] + zone_offset[i] - s
            o_sigma[i] = rsu_sigma[i]
        else:
            o_dist[i] = math.nan
            o_sigma[i] = math.nan
        o_dir[i] = direction
