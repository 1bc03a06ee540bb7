"""The IVU's other sensors in the simulator: odometry, GNSS, the markers' frames.

Each vehicle's sensors as real ones behave, every draw keyed by vehicle
(:mod:`rfbump.sim.draws`), so a vehicle's sensors do the same whatever its
controller does:

- **odometry**: wheel odometry with a per-vehicle scale error (tyre wear and
  pressure), :math:`\\hat s = (1 + \\delta) s`, :math:`\\delta \\sim N(0, \\sigma_\\delta)`;
- **GNSS** (:func:`gnss_tick`, :class:`rfbump.sim.scenario.GnssSpec`): a fix
  every :math:`1/f` s: truth plus white noise, a Gauss-Markov bias per axis,
  multipath jumps (Poisson starts, a normal size, a fixed length), no fix on
  the road's outage stretches or for a vehicle whose receiver is out, a
  spoofer's offset as a fault case; the stated accuracy
  :math:`\\sqrt{w^2+b^2}`; the course with its own noise;
- **markers** (:func:`marker_tick`): every frame of every marker within
  earshot, at the marker's rate within the tick (positions interpolated), its
  RSSI from the marker's own link table and channel (shadowing over short
  distances, Rician fading), fed to the IVU's own pass detector
  (:mod:`rfbump.ivu.marker`), whose confirmed passes become the tick's fixes.
"""

from __future__ import annotations

import math
from typing import Any

from rfbump.ivu import marker as mk
from rfbump.jit import jit
from rfbump.sim import draws as dr

# Per-vehicle GNSS state rows (array G, shape (G_ROWS, n)).
G_BIAS_A, G_BIAS_C, G_EPOCH, G_JUMP_A, G_JUMP_C, G_JUMP_END, G_OUT = range(7)
G_ROWS = 7
# Marker-link shadowing state rows (array MS, shape (MS_ROWS, markers, n)).
MS_A, MS_B, MS_K = range(3)
MS_ROWS = 3


@jit
def odometer_scale(gid: Any, seed: int, sd: float, out: Any) -> None:
    """Each vehicle's odometer scale :math:`1 + \\delta` (keyed by its number)."""
    for i in range(gid.shape[0]):
        out[i] = 1.0 + sd * dr.normal(dr.key(seed, int(gid[i]), dr.P_ODO, 0))


@jit
def gnss_tick(
    lo: int, hi: int, t: float, dt: float, seed: int, gid: Any, x_old: Any, x_now: Any, y: Any,
    v: Any, direction: Any, done: Any, G: Any,
    rate_hz: float, white_m: float, bias_m: float, tau_s: float, mp_per_min: float,
    mp_m: float, mp_s: float, outage_share: float, outage_lo: Any, outage_hi: Any,
    spoof_m: float, spoof_from: float, spoof_drag: float, course_sd: float,
    out_valid: Any, out_along: Any, out_cross: Any, out_sigma: Any, out_course: Any,
    out_t: Any,
) -> None:  # fmt: skip
    """The fixes of slots [lo, hi) due in the tick ending at ``t`` (errors in the road frame).

    Outputs per slot: ``out_valid``, the position the receiver gives as
    (``out_along``, ``out_cross``) in the road frame [m] (the engine turns it
    into latitude and longitude), its stated accuracy, course (degrees off
    the road's forward direction) and the fix's time. A slot with no new
    fix keeps its last one (``out_t`` tells its age).
    """
    period = 1.0 / rate_hz
    phi = math.exp(-period / tau_s)
    innov = bias_m * math.sqrt(max(1.0 - phi * phi, 0.0))
    p_jump = mp_per_min / 60.0 * period
    n_out = outage_lo.shape[0]
    for i in range(lo, hi):
        if done[i] != 0:
            continue
        g = int(gid[i])
        epoch = math.floor(t / period)
        if epoch <= G[G_EPOCH, i]:
            continue
        if G[G_EPOCH, i] < 0:
            # First epoch: the bias at its stationary spread; is this receiver out?
            G[G_BIAS_A, i] = bias_m * dr.normal(dr.key(seed, g, dr.P_GNSS, 1))
            G[G_BIAS_C, i] = bias_m * dr.normal(dr.key(seed, g, dr.P_GNSS, 2))
            G[G_OUT, i] = 1.0 if dr.uniform(dr.key(seed, g, dr.P_GNSS, 3)) < outage_share else 0.0
            G[G_JUMP_END, i] = -1.0
        else:
            for _ in range(int(min(epoch - G[G_EPOCH, i], 50))):
                e = int(G[G_EPOCH, i]) + 1
                G[G_EPOCH, i] = e
                ka = dr.key(seed, g, dr.P_GNSS + 16, e)
                G[G_BIAS_A, i] = phi * G[G_BIAS_A, i] + innov * dr.normal(ka)
                G[G_BIAS_C, i] = phi * G[G_BIAS_C, i] + innov * dr.normal(dr.h32(ka + 7))
        G[G_EPOCH, i] = epoch
        e = int(epoch)
        # Where the vehicle was at the epoch (between the last tick's position and this one's).
        frac = min(max((epoch * period - (t - dt)) / dt, 0.0), 1.0) if dt > 0.0 else 1.0
        xe = x_old[i] + (x_now[i] - x_old[i]) * frac
        if G[G_JUMP_END, i] < t and dr.uniform(dr.key(seed, g, dr.P_GNSS + 32, e)) < p_jump:
            G[G_JUMP_A, i] = mp_m * dr.normal(dr.key(seed, g, dr.P_GNSS + 48, e))
            G[G_JUMP_C, i] = mp_m * dr.normal(dr.key(seed, g, dr.P_GNSS + 64, e))
            G[G_JUMP_END, i] = t + mp_s
        jump = G[G_JUMP_END, i] >= t
        blocked = G[G_OUT, i] > 0
        for j in range(n_out):
            if outage_lo[j] <= xe <= outage_hi[j]:
                blocked = True
        if blocked:
            out_valid[i] = False
            continue
        wa = white_m * dr.normal(dr.key(seed, g, dr.P_GNSS + 80, e))
        wc = white_m * dr.normal(dr.key(seed, g, dr.P_GNSS + 96, e))
        ea = G[G_BIAS_A, i] + wa + (G[G_JUMP_A, i] if jump else 0.0)
        ec = G[G_BIAS_C, i] + wc + (G[G_JUMP_C, i] if jump else 0.0)
        # A spoofer's offset along the vehicle's travel, built up from where it takes over.
        if spoof_m != 0.0:
            gone = (xe - spoof_from) * direction[i]
            if gone >= 0.0:
                if spoof_drag > 0.0:
                    mag = min(abs(spoof_m), spoof_drag * gone / max(v[i], 0.5))
                    ea += math.copysign(mag, spoof_m) * direction[i]
                else:
                    ea += spoof_m * direction[i]
        out_valid[i] = True
        out_along[i] = xe + ea
        out_cross[i] = y[i] + ec
        out_sigma[i] = math.sqrt(white_m * white_m + bias_m * bias_m)
        cz = course_sd * dr.normal(dr.key(seed, g, dr.P_GNSS + 112, e))
        out_course[i] = (0.0 if direction[i] > 0 else 180.0) + cz if v[i] > 2.0 else math.nan
        out_t[i] = epoch * period


@jit
def marker_tick(
    lo: int, hi: int, tick: int, dt: float, seed: int, gid: Any, x_old: Any, x_new: Any,
    odo_old: Any, odo_new: Any, lane: Any, direction: Any, done: Any,
    m_x: Any, m_ids: Any, m_rate: Any, m_range: Any, tab_u0: Any, tab_du: Any, tab_scale: Any,
    tab_vals: Any, tab_npts: Any, m_sigma: Any, m_decorr: Any, fade_tab: Any, detect_dbm: float,
    MS: Any, MK: Any, out_id: Any, out_odo: Any,
) -> int:  # fmt: skip
    """Every marker frame of the tick for slots [lo, hi), through each IVU's pass detector.

    Frames at each marker's rate, at positions and odometer readings
    interpolated between the tick's start (``x_old``, ``odo_old``) and end;
    RSSI from the marker's link table (``tab_*`` as in
    :func:`rfbump.sim.kernels.links`), its shadowing (keyed by vehicle,
    marker and place) and fading (``fade_tab``, keyed by frame); those
    detected (``detect_dbm``) go to :func:`rfbump.ivu.marker.frame`, then
    :func:`rfbump.ivu.marker.tick` at the tick's end. ``out_id``/``out_odo``:
    the confirmed pass of each slot (-1/NaN: none). Returns the frames made.
    """
    nm = m_x.shape[0]
    made = 0
    for i in range(lo, hi):
        out_id[i] = -1
        out_odo[i] = math.nan
        if done[i] != 0:
            continue
        g = int(gid[i])
        for r in range(nm):
            if abs(x_new[i] - m_x[r]) > m_range[r] and abs(x_old[i] - m_x[r]) > m_range[r]:
                continue
            rate = m_rate[r]
            first = math.ceil(tick * dt * rate)
            last = math.floor((tick + 1) * dt * rate - 1e-9)
            node = max(m_decorr[r] / 8.0, 0.1)
            rho = math.exp(-node / m_decorr[r])
            innov = m_sigma[r] * math.sqrt(max(1.0 - rho * rho, 0.0))
            b = (64 + r) * dr.N_PURPOSES
            for fno in range(first, last + 1):
                frac = (fno / rate - tick * dt) / dt
                xf = x_old[i] + (x_new[i] - x_old[i]) * frac
                of = odo_old[i] + (odo_new[i] - odo_old[i]) * frac
                u = math.asinh((xf - m_x[r]) / tab_scale[r])
                pos = (u - tab_u0[r]) / tab_du[r]
                k = min(max(math.floor(pos), 0), tab_npts[r] - 2)
                f = min(max(pos - k, 0.0), 1.0)
                ln = lane[i]
                rx = tab_vals[r, ln, k, 0] * (1.0 - f) + tab_vals[r, ln, k + 1, 0] * f
                if m_sigma[r] > 0.0:
                    qv = xf * direction[i] / node
                    jv = math.floor(qv)
                    kf = MS[MS_K, r, i]
                    kk = jv if math.isnan(kf) else int(kf)
                    if math.isnan(kf) or jv - kk > 8 or jv < kk:
                        a = m_sigma[r] * dr.normal(dr.key(seed, g, b + dr.P_MARKER, jv))
                        MS[MS_A, r, i] = a
                        MS[MS_B, r, i] = rho * a + innov * dr.normal(
                            dr.key(seed, g, b + dr.P_MARKER, jv + 1)
                        )
                        kk = jv
                    while kk < jv:
                        kk += 1
                        a = MS[MS_B, r, i]
                        MS[MS_A, r, i] = a
                        MS[MS_B, r, i] = rho * a + innov * dr.normal(
                            dr.key(seed, g, b + dr.P_MARKER, kk + 1)
                        )
                    MS[MS_K, r, i] = kk
                    a = MS[MS_A, r, i]
                    rx += a + (MS[MS_B, r, i] - a) * (qv - kk)
                if fade_tab.shape[0] > 1:
                    rx += dr.from_table(fade_tab, dr.uniform(dr.key(seed, g, b + dr.P_FADE, fno)))
                made += 1
                if rx >= detect_dbm:
                    mk.frame(MK, i, m_ids[r], rx, of)
        mid, fix = mk.tick(MK, i, odo_new[i])
        if mid >= 0:
            out_id[i] = mid
            out_odo[i] = fix
    return made
