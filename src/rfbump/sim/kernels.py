"""Fused per-vehicle loops of the engine's tick: radio links in range, channel, dynamics.

The engine (:mod:`rfbump.sim.engine`) calls, for one chunk of vehicles and one
tick, :func:`select_pairs` (which vehicle-RSU links are within radio range),
:func:`links` (each link's received power, detection and decoding),
:func:`frames_of` (the frames, as the controller takes them), the IVU
controller (compiled, :func:`rfbump.ivu.controller.step`, not here) and
:func:`post_tick` (events, car-following, limiter, vehicle model, kinematics,
zone book-keeping). Each is one pass over the chunk instead of dozens of NumPy
expressions, each allocating and walking whole arrays.

With the ``sim`` extra installed these are compiled by Numba (``nogil``,
cached on disk); without it the very same Python functions run as they are,
giving the same results, several hundred times slower (fine for a few
vehicles; install ``rfbump[sim]`` for more). :data:`HAVE_NUMBA` says which.

Per-vehicle quantities live in the rows of three 2-D arrays, one column per
vehicle slot of the chunk: ``F`` (float64, rows named ``F_*``), ``I`` (int64,
rows ``I_*``) and ``R`` (float64, shape ``(rows, rsus, slots)``, rows ``R_*``).
The radio's random draws are keyed (:mod:`rfbump.sim.draws`): each is a
function of the run's seed, the vehicle, the RSU, what it is for and where or
when, so a vehicle meets the same channel whatever else is on the road.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from rfbump.jit import HAVE_NUMBA, jit_inline
from rfbump.jit import jit as _jit
from rfbump.sim import draws as dr

__all__ = ["HAVE_NUMBA"]


# --- row layout ------------------------------------------------------------------

F_X, F_V, F_A, F_ODO, F_LIMIT, F_DESIRED, F_EXIT, F_DIR = range(8)
F_MASS, F_CDA, F_CRR, F_POWER, F_AMAX, F_ALPHA, F_LENGTH, F_BRAKE = range(8, 16)
F_SPAWN, F_EXIT_S, F_FINAL_LIMIT, F_FINAL_SPEED = range(16, 20)
F_PEAK_DECEL, F_PEAK_DEMAND, F_PEAK_JERK = range(20, 23)
F_XN, F_VN, F_AN, F_XOLD, F_VOLD, F_AOLD, F_TDIST = range(23, 30)
F_ROWS = 30

I_GID, I_LANE, I_LEADER, I_FINAL_STATE, I_FALSE_BRAKINGS, I_PREV_CODE = range(6)
I_DONE, I_BINDING, I_COLLIDED, I_SEEN_FRAME, I_SEEN_DECODE, I_SEEN_DIR = range(6, 12)
I_TARGET, I_EVBITS = range(12, 14)
I_ROWS = 14

R_SHADOW, R_SHADOW_X, R_ZONE_V, R_ZONE_VMAX, R_ZONE_T = range(5)
R_TRIG_X, R_TRIG_V, R_IVU_ERR, R_SERVED = range(5, 9)
# Keyed shadowing (:func:`links`): the link's node index along its travel
# coordinate (NaN: not started) and the value at the next node (R_SHADOW
# holds the value at the node itself).
R_SH_K, R_SH_B = range(9, 11)
R_ROWS = 11

# Event bits of I_EVBITS (zone events per RSU in the separate ``zbits`` array).
EV_FIRST_FRAME = 1
EV_FIRST_DECODE = 2
EV_DIRECTION = 4
EV_IVU_ZONE = 8
EV_FALSE_BRAKING = 16
EV_TRIGGER = 32
EV_RELEASED = 64
EV_EXITED = 128
EV_ZONE = 256
ZB_ENTERED = 1
ZB_LEFT = 2
# A limit this close above a zone's speed holds it [m/s] (0.5 km/h).
HELD_TOL_MPS = 0.5 / 3.6

# physics/vehicle.py and physics/idm.py constants, repeated as plain floats.
_AIR_DENSITY_KGPM3 = 1.225
_MIN_GAP_M = 0.1


@_jit
def select_pairs(
    lo: int,
    hi: int,
    x: Any,
    done: Any,
    beacon: Any,
    rsu_x: Any,
    ranges: Any,
    pair_v: Any,
    pair_r: Any,
) -> tuple[int, int]:
    """Vehicle-RSU links of slots [lo, hi) to compute this tick, by vehicle then RSU.

    ``beacon`` lists the RSUs that send a beacon in this tick. A link counts
    when the vehicle is still on the road and within the RSU's radio range
    along the road. Returns (links written to ``pair_v``/``pair_r``, links
    skipped as out of range).
    """
    n = 0
    skipped = 0
    for i in range(lo, hi):
        if done[i] != 0:
            continue
        for j in range(beacon.shape[0]):
            r = beacon[j]
            if abs(x[i] - rsu_x[r]) < ranges[r]:
                pair_v[n] = i
                pair_r[n] = r
                n += 1
            else:
                skipped += 1
    return n, skipped


def receiver_z(seed: int, gid: Any) -> Any:
    """The standard normal of each vehicle's receiver offset (:func:`links`), keyed by its id."""
    return dr.normals(seed, gid, dr.P_RECEIVER, 0)


@_jit
def links(
    n_pairs: int,
    pair_v: Any,
    pair_r: Any,
    x: Any,
    lane: Any,
    gid: Any,
    direction: Any,
    tick: int,
    seed: int,
    tab_u0: Any,
    tab_du: Any,
    tab_scale: Any,
    tab_xtx: Any,
    tab_vals: Any,
    tab_npts: Any,
    site_field: Any,
    site_x0_m: float,
    site_step_m: float,
    R: Any,
    sigma_db: float,
    decorrelation_m: float,
    node_m: float,
    fade_db_table: Any,
    block_std_db: float,
    receiver_sd_db: float,
    receiver_z: Any,
    detect_dbm: float,
    per_lo_dbm: float,
    per_step_db: float,
    per_tab: Any,
    out_rssi: Any,
    out_dec: Any,
) -> None:
    """Received power of every link in range and whether its frame is detected and decoded.

    For link :math:`p` (vehicle :math:`i`, RSU :math:`r`), see
    :mod:`rfbump.radio.channel`:

    .. math::
        P = \\bar P_r(x_i, \\mathrm{lane}_i) + S_{site}(x_i) + S_i(x_i) + F - B + O_i

    with :math:`\\bar P` interpolated in the RSU's :class:`~rfbump.radio.channel.LinkTable`;
    :math:`S_{site}` the site's fixed shadowing along the lane (``site_field``,
    shape ``(rsus, lanes, nodes)``, nodes every ``site_step_m`` from
    ``site_x0_m``; the same for every vehicle), :math:`S_i` the vehicle's own
    Gudmundson shadowing of deviation ``sigma_db``: a first-order
    autoregression over nodes ``node_m`` apart along its travel,
    :math:`S_{k+1} = \\rho S_k + \\sigma\\sqrt{1-\\rho^2} z_{k+1}`,
    :math:`\\rho = e^{-\\Delta/d_c}`, interpolated linearly between nodes;
    :math:`F = 10\\log_{10}|h|^2` the fading (:mod:`rfbump.radio.fading`, drawn by
    inverse CDF from ``fade_db_table``, a :func:`rfbump.sim.draws.quantile_table`;
    one entry: no fading) and
    :math:`B = \\max(0, \\mu_B(d) + \\sigma_B z_B)` when the link is drawn NLOSv
    (TR 37.885 6.2.1), and :math:`O_i \\sim N(0, \\sigma_O^2)` the vehicle's
    receiver offset (``receiver_sd_db`` times ``receiver_z``, the vehicle
    slot's standard normal, drawn once per vehicle by :func:`receiver_z`). Every draw
    is keyed (:mod:`rfbump.sim.draws`): the shadowing by (vehicle, RSU, node),
    the offset by vehicle, the rest by (vehicle, RSU, tick), so a vehicle meets the same channel
    whatever its speed. Outputs per link:
    ``out_rssi`` (NaN: not detected, below ``detect_dbm``) and ``out_dec``.
    """
    rho = math.exp(-node_m / decorrelation_m)
    innov = sigma_db * math.sqrt(max(1.0 - rho * rho, 0.0))
    restart = 4.0 * decorrelation_m / node_m + 2.0
    n_per = per_tab.shape[0]
    n_site = site_field.shape[2]
    for p in range(n_pairs):
        i = pair_v[p]
        r = pair_r[p]
        g = int(gid[i])
        b = int(r) * dr.N_PURPOSES
        u = math.asinh((x[i] - tab_xtx[r]) / tab_scale[r])
        pos = (u - tab_u0[r]) / tab_du[r]
        k = math.floor(pos)
        if k < 0:
            k = 0
            f = 0.0
        elif k >= tab_npts[r] - 1:
            k = tab_npts[r] - 2
            f = 1.0
        else:
            f = pos - k
        ln = lane[i]
        rx = tab_vals[r, ln, k, 0] * (1.0 - f) + tab_vals[r, ln, k + 1, 0] * f
        if n_site > 1:
            q = (x[i] - site_x0_m) / site_step_m
            j = math.floor(q)
            if j < 0:
                j = 0
                fq = 0.0
            elif j >= n_site - 1:
                j = n_site - 2
                fq = 1.0
            else:
                fq = q - j
            rx += site_field[r, ln, j] * (1.0 - fq) + site_field[r, ln, j + 1] * fq
        if sigma_db > 0.0:
            qv = x[i] * direction[i] / node_m
            jv = math.floor(qv)
            kf = R[R_SH_K, r, i]
            kk = jv if math.isnan(kf) else int(kf)
            if math.isnan(kf) or jv - kk > restart or jv < kk:
                a = sigma_db * dr.normal(dr.key(seed, g, b + dr.P_SHADOW, jv))
                R[R_SHADOW, r, i] = a
                R[R_SH_B, r, i] = rho * a + innov * dr.normal(
                    dr.key(seed, g, b + dr.P_SHADOW, jv + 1)
                )
                kk = jv
            while kk < jv:
                kk += 1
                a = R[R_SH_B, r, i]
                R[R_SHADOW, r, i] = a
                R[R_SH_B, r, i] = rho * a + innov * dr.normal(
                    dr.key(seed, g, b + dr.P_SHADOW, kk + 1)
                )
            R[R_SH_K, r, i] = kk
            a = R[R_SHADOW, r, i]
            rx += a + (R[R_SH_B, r, i] - a) * (qv - kk)
        if fade_db_table.shape[0] > 1:
            rx += dr.from_table(fade_db_table, dr.uniform(dr.key(seed, g, b + dr.P_FADE, tick)))
        if receiver_sd_db > 0.0:
            rx += receiver_sd_db * receiver_z[i]
        if block_std_db > 0.0:
            p_los = tab_vals[r, ln, k, 1] * (1.0 - f) + tab_vals[r, ln, k + 1, 1] * f
            if dr.uniform(dr.key(seed, g, b + dr.P_BLOCK_LOS, tick)) >= p_los:
                mb = tab_vals[r, ln, k, 2] * (1.0 - f) + tab_vals[r, ln, k + 1, 2] * f
                loss = mb + block_std_db * dr.normal(dr.key(seed, g, b + dr.P_BLOCK_LOSS, tick))
                if loss > 0.0:
                    rx -= loss
        if not rx >= detect_dbm:
            out_rssi[p] = np.nan
            out_dec[p] = False
            continue
        qp = (rx - per_lo_dbm) / per_step_db
        if qp <= 0.0:
            per = per_tab[0]
        elif qp >= n_per - 1:
            per = per_tab[n_per - 1]
        else:
            kq = int(qp)
            fp = qp - kq
            per = per_tab[kq] * (1.0 - fp) + per_tab[kq + 1] * fp
        out_rssi[p] = rx
        out_dec[p] = dr.uniform(dr.key(seed, g, b + dr.P_DECODE, tick)) >= per


@jit_inline
def _target(
    R: Any, i: int, xs: float, ds: float, zone_start: Any, zone_end: Any
) -> tuple[int, float]:
    """The zone vehicle ``i`` approaches: the nearest served zone whose end is still ahead.

    Returns its RSU index and the distance to its start (index 0, inf: none).
    """
    target = 0
    tdist = np.inf
    for r in range(zone_start.shape[0]):
        if R[R_SERVED, r, i] > 0.0 and (zone_end[r] - xs) * ds > 0.0:
            dz = (zone_start[r] - xs) * ds
            if dz < tdist:
                tdist = dz
                target = r
    return target, tdist


@jit_inline
def _idm(
    vs: float, desired: float, a_max: float, has_lead: bool, gap: float, dv: float,
    delta: float, jam_m: float, headway_s: float, comfort_mps2: float,
) -> float:  # fmt: skip
    """The IDM acceleration (:mod:`rfbump.physics.idm`) [m/s^2]; ``gap``, ``dv`` to the leader."""
    ratio = vs / max(desired, 0.1)
    if delta == 4.0:  # the usual exponent: two products instead of pow
        ratio *= ratio
        a_idm = 1.0 - ratio * ratio
    else:
        a_idm = 1.0 - ratio**delta
    if has_lead:
        s_star = jam_m + max(
            0.0, vs * headway_s + vs * dv / (2.0 * math.sqrt(a_max * comfort_mps2))
        )
        a_idm -= (s_star / max(gap, _MIN_GAP_M)) ** 2
    return a_idm * a_max


@jit_inline
def _zones(
    R: Any, zbits: Any, i: int, xs: float, x_new: float, vs: float, v_new: float, ds: float,
    t: float, dt: float, zone_start: Any, zone_end: Any,
) -> int:  # fmt: skip
    """Vehicle ``i``'s zone crossings this tick (``xs`` to ``x_new``): entries, speeds, exits.

    At an entry the speed and time are interpolated at the zone start; inside, the
    highest speed is kept. Sets ``zbits`` per RSU; returns :data:`EV_ZONE` if any.
    """
    evb = 0
    for r in range(zone_start.shape[0]):
        if R[R_SERVED, r, i] <= 0.0:
            continue
        zb = 0
        s0 = (xs - zone_start[r]) * ds
        s1 = (x_new - zone_start[r]) * ds
        if s0 < 0.0 and s1 >= 0.0:
            frac = -s0 / max(s1 - s0, 1e-12)
            R[R_ZONE_V, r, i] = vs + (v_new - vs) * frac
            R[R_ZONE_T, r, i] = t - dt + frac * dt
            zb |= ZB_ENTERED
        e1 = (x_new - zone_end[r]) * ds
        if s1 >= 0.0 and e1 <= 0.0:
            cur = R[R_ZONE_VMAX, r, i]
            if math.isnan(cur) or v_new > cur:
                R[R_ZONE_VMAX, r, i] = v_new
        e0 = (xs - zone_end[r]) * ds
        if e0 < 0.0 and e1 >= 0.0:
            zb |= ZB_LEFT
        zbits[r, i] = zb
        if zb != 0:
            evb |= EV_ZONE
    return evb


@jit_inline
def _episode(
    R: Any,
    I: Any,  # noqa: E741 - the int64 rows, as in the module docstring
    i: int, live: bool, limiting: bool, lim: float, vs: float, xs: float, has_target: bool,
    target: int, at_speed_mps: float, margin_mps: float,
) -> int:  # fmt: skip
    """Vehicle ``i``'s braking episode this tick: begun, going on, or ended; its event bits.

    An episode: the IVU brakes or holds a zone, or its limit holds the vehicle
    below the speed it had. Its onset is the trigger (a zone ahead) or a false
    braking (none); its end a release.
    """
    evb = 0
    acting = (limiting and lim < vs - at_speed_mps) or lim < vs - margin_mps
    was = I[I_BINDING, i] != 0
    now = live and (acting or (was and limiting))
    if now and not was:
        if has_target:
            if math.isnan(R[R_TRIG_X, target, i]):
                R[R_TRIG_X, target, i] = xs
                R[R_TRIG_V, target, i] = vs
                evb |= EV_TRIGGER
        else:
            I[I_FALSE_BRAKINGS, i] += 1
            evb |= EV_FALSE_BRAKING
    if live and was and not now:
        evb |= EV_RELEASED
    I[I_BINDING, i] = 1 if now else 0
    return evb


@_jit
def post_tick(
    lo: int,
    hi: int,
    t: float,
    dt: float,
    F: Any,
    I: Any,  # noqa: E741 - the int64 rows, as in the module docstring
    R: Any,
    zbits: Any,
    cmd_limit: Any,
    cmd_est: Any,
    cmd_dir: Any,
    cmd_state: Any,
    got: Any,
    dec: Any,
    zone_start: Any,
    zone_end: Any,
    ranges: Any,
    limiting_tab: Any,
    zone_speed_mps: Any,
    idm_headway_s: float,
    idm_jam_m: float,
    idm_comfort_mps2: float,
    idm_delta: float,
    limiter_tau_s: float,
    g_mps2: float,
    limit_at_speed_mps: float,
    binding_margin_mps: float,
    hist: Any,
    hist_bin_m: float,
) -> None:
    """Everything after the controller for slots [lo, hi): events, dynamics, book-keeping.

    Per vehicle on the road (commands ``cmd_*`` are indexed ``i - lo``):

    - events: first frame, first decode, direction decided; the zone it
      approaches (nearest served zone not yet left, within radio range) and
      the ranging error against it; where the IVU first holds the zone speed
      (its limit within :data:`HELD_TOL_MPS` of the target zone's speed);
    - dynamics (:mod:`rfbump.physics.idm`, :mod:`rfbump.physics.vehicle`):
      :math:`a_{cmd} = \\mathrm{clip}(\\min(a_{IDM}, (L - v)/\\tau_{lim}),
      -b_{max}, \\max(a_{avail}, 0))`, first-order actuator
      :math:`a \\leftarrow a + (a_{cmd} - a)\\alpha`, :math:`v' = \\max(0, v + a\\Delta t)`,
      trapezoidal :math:`x' = x + d\\,(v + v')\\Delta t/2`;
    - braking onsets (trigger or false braking), releases, zone crossings
      (speed interpolated at the zone start), exits.

    Leaders are read before anyone moves (positions and speeds are committed
    at the end), as in a vectorized step.
    """
    n_hist = hist.shape[0]
    for i in range(lo, hi):
        j = i - lo
        live = I[I_DONE, i] == 0
        evb = 0
        code = cmd_state[j]
        lim = cmd_limit[j] if live else F[F_LIMIT, i]
        F[F_LIMIT, i] = lim
        est = cmd_est[j]
        if live and got[i]:
            if I[I_SEEN_FRAME, i] == 0:
                evb |= EV_FIRST_FRAME
                I[I_SEEN_FRAME, i] = 1
            if dec[i] and I[I_SEEN_DECODE, i] == 0:
                evb |= EV_FIRST_DECODE
                I[I_SEEN_DECODE, i] = 1
        if live and cmd_dir[j] != 0 and I[I_SEEN_DIR, i] == 0:
            evb |= EV_DIRECTION
            I[I_SEEN_DIR, i] = 1
        xs = F[F_X, i]
        ds = F[F_DIR, i]
        target, tdist = _target(R, i, xs, ds, zone_start, zone_end)
        has_target = tdist < np.inf and tdist <= ranges[target]
        I[I_TARGET, i] = target
        F[F_TDIST, i] = tdist if has_target else np.nan
        if live and has_target and math.isfinite(est) and tdist > 0.0:
            b = int(abs(est - tdist) / hist_bin_m)
            if b > n_hist - 1:
                b = n_hist - 1
            hist[b] += 1
        # The zone speed is first held: the limit reaches the target zone's speed.
        held = live and has_target and lim <= zone_speed_mps[target] + HELD_TOL_MPS
        if held and math.isnan(R[R_IVU_ERR, target, i]):
            R[R_IVU_ERR, target, i] = tdist
            evb |= EV_IVU_ZONE
        I[I_PREV_CODE, i] = code

        # Dynamics.
        vs = F[F_V, i]
        ls = I[I_LEADER, i]
        has_lead = ls >= 0 and ls < hi and I[I_DONE, ls] == 0
        a_max = F[F_AMAX, i]
        gap = (F[F_X, ls] - xs) * ds - F[F_LENGTH, ls] if has_lead else np.inf
        dv = vs - F[F_V, ls] if has_lead else 0.0
        a_idm = _idm(vs, F[F_DESIRED, i], a_max, has_lead, gap, dv, idm_delta, idm_jam_m,
                     idm_headway_s, idm_comfort_mps2)  # fmt: skip
        demand = min(a_idm, (lim - vs) / limiter_tau_s)
        mass = F[F_MASS, i]
        traction = min(a_max, F[F_POWER, i] / (mass * max(vs, 1.0)))
        resist = 0.5 * _AIR_DENSITY_KGPM3 * F[F_CDA, i] * vs * vs / mass + F[F_CRR, i] * g_mps2
        a_hi = max(traction - resist, 0.0)
        brake = F[F_BRAKE, i]
        cmd_a = min(max(demand, -brake), a_hi)
        a_old = F[F_A, i]
        a_new = max(a_old + (cmd_a - a_old) * F[F_ALPHA, i], -brake)
        v_new = max(vs + a_new * dt, 0.0)
        if live:
            a_new = (v_new - vs) / dt
            x_new = xs + ds * 0.5 * (vs + v_new) * dt
            if -a_new > F[F_PEAK_DECEL, i]:
                F[F_PEAK_DECEL, i] = -a_new
            if -demand > F[F_PEAK_DEMAND, i]:
                F[F_PEAK_DEMAND, i] = -demand
            jerk = abs(a_new - a_old) / dt
            if jerk > F[F_PEAK_JERK, i]:
                F[F_PEAK_JERK, i] = jerk
            if gap < 0.0:
                I[I_COLLIDED, i] = 1
        else:
            a_new = 0.0
            v_new = vs
            x_new = xs
        F[F_ODO, i] += abs(x_new - xs)

        evb |= _episode(R, I, i, live, limiting_tab[code], lim, vs, xs, has_target, target,
                        limit_at_speed_mps, binding_margin_mps)  # fmt: skip
        if live:
            evb |= _zones(R, zbits, i, xs, x_new, vs, v_new, ds, t, dt, zone_start, zone_end)
            if (x_new - F[F_EXIT, i]) * ds >= 0.0:
                evb |= EV_EXITED
                F[F_EXIT_S, i] = t
                F[F_FINAL_LIMIT, i] = lim
                F[F_FINAL_SPEED, i] = v_new
                I[I_FINAL_STATE, i] = code
        F[F_XN, i] = x_new
        F[F_VN, i] = v_new
        F[F_AN, i] = a_new
        F[F_XOLD, i] = xs
        F[F_VOLD, i] = vs
        F[F_AOLD, i] = a_old
        I[I_EVBITS, i] = evb
    for i in range(lo, hi):
        F[F_X, i] = F[F_XN, i]
        F[F_V, i] = F[F_VN, i]
        F[F_A, i] = F[F_AN, i]
        if I[I_EVBITS, i] & EV_EXITED:
            I[I_DONE, i] = 1


@_jit
def oracle(
    lo: int,
    hi: int,
    F: Any,
    I: Any,  # noqa: E741 - the int64 rows, as in the module docstring
    R: Any,
    zone_start: Any,
    zone_end: Any,
    zone_speed_mps: Any,
    plan_decel_mps2: float,
    lag_s: float,
    release_mps: float,
    braking_code: int,
    zone_code: int,
    released_code: int,
    out_limit: Any,
    out_state: Any,
    out_est: Any,
    out_dir: Any,
) -> None:
    """The oracle IVU: the braking plan to the zone, from exactly where the zone is.

    For slots [lo, hi) (outputs indexed ``i - lo``): the nearest served zone
    whose end is ahead, at true distance :math:`d` from the vehicle's front,

    .. math::
        L = \\sqrt{v_z^2 + 2 a_{plan} \\max(d - v\\,t_{lag}, 0)}

    capped at the release speed, :math:`v_z` inside the zone, the release
    speed past it. No radio, no estimate: the floor of the time any IVU that
    brakes on the same plan (``plan_decel_mps2``, ``lag_s``) can lose.
    """
    nr = zone_start.shape[0]
    for i in range(lo, hi):
        j = i - lo
        xs = F[F_X, i]
        ds = F[F_DIR, i]
        v = F[F_V, i]
        lim = release_mps
        state = released_code
        dist = np.nan
        for r in range(nr):
            if R[R_SERVED, r, i] <= 0.0 or (zone_end[r] - xs) * ds <= 0.0:
                continue
            d = (zone_start[r] - xs) * ds
            vz = zone_speed_mps[r]
            if d <= 0.0:
                cand = vz
            else:
                room = max(d - v * lag_s, 0.0)
                cand = math.sqrt(vz * vz + 2.0 * plan_decel_mps2 * room)
            if cand < lim:
                lim = cand
                state = zone_code if d <= 0.0 else braking_code
                dist = d
        out_limit[j] = lim
        out_state[j] = state if lim < release_mps else released_code
        out_est[j] = dist
        out_dir[j] = 1


@_jit
def frames_of(
    lo: int,
    n_pairs: int,
    pair_v: Any,
    pair_r: Any,
    pair_rssi: Any,
    pair_dec: Any,
    rsu_ids: Any,
    zone_speed_kmh: Any,
    zone_length_m: Any,
    zone_offset_m: Any,
    marker_offset_m: Any,
    bearing_deg: Any,
    zone_lat_deg: Any,
    zone_lon_deg: Any,
    o_vehicle: Any,
    o_rsu: Any,
    o_rssi: Any,
    o_dec: Any,
    o_vz: Any,
    o_len: Any,
    o_off: Any,
    o_mark: Any,
    o_bear: Any,
    o_lat: Any,
    o_lon: Any,
    best: Any,
    count: Any,
) -> int:
    """The tick's detected frames as the controller's flat list (vehicle ``i - lo``, sorted).

    Links come from :func:`select_pairs` in vehicle order, so the frames do
    too; each carries its RSU's payload (per-RSU arrays). Also per vehicle
    slot: the strongest frame's RSSI (``best``, which the caller sets to NaN
    first) and how many frames (``count``, set to 0 first). Returns the
    number of frames.
    """
    m = 0
    for p in range(n_pairs):
        i = pair_v[p]
        rx = pair_rssi[p]
        if math.isnan(rx):
            continue
        r = pair_r[p]
        o_vehicle[m] = i - lo
        o_rsu[m] = rsu_ids[r]
        o_rssi[m] = rx
        o_dec[m] = pair_dec[p]
        o_vz[m] = zone_speed_kmh[r]
        o_len[m] = zone_length_m[r]
        o_off[m] = zone_offset_m[r]
        o_mark[m] = marker_offset_m[r]
        o_bear[m] = bearing_deg[r]
        o_lat[m] = zone_lat_deg[r]
        o_lon[m] = zone_lon_deg[r]
        if math.isnan(best[i]) or rx > best[i]:
            best[i] = rx
        count[i] += 1
        m += 1
    return m
