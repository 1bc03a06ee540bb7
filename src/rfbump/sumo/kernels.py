"""Fused per-step loops of the co-simulation: SUMO's observations in, limiter commands out.

Each SUMO step the runner reads the positions and speeds (libsumo getters) of every
vehicle in the network into arrays and calls :func:`observe` once: one pass
that does the per-vehicle book-keeping of the metrics (speed profile, speed on
the bump site and in the zone, hard braking) and fills the IVU pool's input
rows (road-frame position, lane, speed, odometer) for the equipped vehicles.
The radio (:class:`rfbump.sumo.radio_link.RadioLinks`: the simulator's own
kernels :func:`rfbump.sim.kernels.select_pairs`,
:func:`rfbump.sim.kernels.links` and :func:`rfbump.sim.kernels.frames_of`)
and the controller (:func:`rfbump.ivu.controller.step`) run next;
:func:`commands` then turns the controller's limits into the few
``setMaxSpeed`` calls that change something, and keeps the IVU book-keeping.

One pass each instead of some hundred NumPy expressions per step: besides
their own cost, those expressions' temporaries and the interpreter's code
evict SUMO's working set from the caches between steps, and SUMO's own step
was measured 30-60 % slower after them than in a plain replay of the same
traffic (``benchmarks/bench_sumo.py``).

With the ``sim`` extra installed these are compiled by Numba (``nogil``,
cached on disk); without it the same Python functions run as they are (same
results, far slower).
"""

from __future__ import annotations

import math
from typing import Any

from rfbump.jit import HAVE_NUMBA
from rfbump.jit import jit as _jit

__all__ = ["HAVE_NUMBA"]


# Rows of the fleet's float table ``FF`` (one column per vehicle of the run).
FF_BUMP_KMH, FF_ZONE_KMH, FF_V_PREV, FF_ALONG0, FF_MIN_LIMIT_KMH = range(5)
FF_RELEASE_START_M, FF_RELEASED_AFTER_M = range(5, 7)
FF_ROWS = 7
# Rows of the fleet's int table ``FI``.
FI_CW, FI_EQUIPPED, FI_ROW, FI_HARD_NOW, FI_HARD_ANY = range(5)
FI_LIMITED_ANY, FI_LIMITED_NOW, FI_EPISODES = range(5, 8)
FI_ROWS = 8
# Rows of the IVU pool's float table ``PF`` (one column per controller row):
# road-frame x [m], speed [m/s], the IVU's odometer [m] (its wheel odometry,
# scale error included), position relative to the bump site [m], what SUMO
# was last told [m/s], the vehicle type's own maximum [m/s], the direction of
# travel on the road frame (+1, -1) and the odometer's scale 1 + delta.
PF_X, PF_SPEED, PF_ODO, PF_REL, PF_COMMANDED, PF_TYPE_MAX, PF_DIR, PF_ODO_SCALE = range(8)
PF_ROWS = 8
# Rows of the IVU pool's int table ``PI``: fleet index (-1: free row), absent
# this step, lane index, held at its zone's speed in this episode, the hold's
# end recorded in this episode.
PI_GI, PI_ABSENT, PI_LANE, PI_HELD, PI_RELEASE_SEEN = range(5)
PI_ROWS = 5
#: A limit within this of the binding zone's speed holds it [m/s].
HOLD_TOL_MPS = 1e-3


@_jit
def observe(
    k: int,
    gidx: Any,
    xy: Any,
    v: Any,
    along: Any,
    odo: Any,
    along_from_x: bool,
    road_length_m: float,
    dt_s: float,
    FF: Any,
    FI: Any,
    starts: Any,
    zone_len: Any,
    bump_length_m: float,
    prof_lo_m: float,
    prof_bin_m: float,
    speed_sum: Any,
    speed_n: Any,
    hard_mps2: float,
    rf: bool,
    PF: Any,
    PI: Any,
    frame: Any,
    lanes_y: Any,
    idle: Any,
) -> tuple[int, int, int]:
    """Book-keep one SUMO step of the ``k`` vehicles in the network; fill the IVU rows.

    Per vehicle :math:`i` (fleet index ``gidx[i]``, carriageway code
    :math:`c`, network position ``x, y = xy[2i], xy[2i + 1]`` [m], speed
    ``v[i]`` [m/s]):

    - position along its path :math:`s` (``along``, or on the generated road
      :math:`s = x` eastbound and :math:`s = L - x` westbound); relative to
      the start of the last bump site reached, or of the first before any:
      :math:`r = s - s_{site}`;
    - acceleration :math:`a = (v - v_{prev}) / \\Delta t` (0 in its first
      step): SUMO's own, which its Euler update defines the same way; a hard
      braking event starts when :math:`a < -` ``hard_mps2``;
    - the mean speed profile in bins of ``prof_bin_m`` from ``prof_lo_m``
      relative to the carriageway's first site, its highest speed on the bump
      site (:math:`0 \\le r <` ``bump_length_m``) and, in the RF arms, in its
      zone (:math:`0 \\le r \\le` zone length);
    - an equipped vehicle with an IVU row fills it: the radio frame's
      :math:`x` (``frame`` = ``(x0, y0, cos h, sin h)``, rotation of the
      network into the RSU's road frame), the nearest of ``lanes_y``
      (road-frame lateral, sorted), speed, the IVU's odometer (the distance
      driven, ``odo``, or on the generated road :math:`s - s_0` since its
      first step, times the row's scale ``PF_ODO_SCALE``, the wheel
      odometry's own error; SUMO's own odometer also counts 0.1 m for each
      junction's internal lane, which has no extent along the road) and
      :math:`r`.

    Rows not filled are marked absent. Returns (hard braking events started,
    equipped vehicles present, IVU rows among them that are not ``idle``:
    whose controller state a tick with no frame would change).
    """
    nb = speed_sum.shape[0] // 2
    width = starts.shape[1]
    n_lanes = lanes_y.shape[0]
    for j in range(PI.shape[1]):
        PI[PI_ABSENT, j] = 1
    x0 = frame[0]
    y0 = frame[1]
    ch = frame[2]
    sh = frame[3]
    events = 0
    present = 0
    busy = 0
    for i in range(k):
        g = gidx[i]
        c = FI[FI_CW, g]
        xi = xy[2 * i]
        s = (xi if c == 0 else road_length_m - xi) if along_from_x else along[i]
        # The last site reached (the first before any).
        site = 0
        for j in range(1, width):
            if s >= starts[c, j]:
                site = j
        rel = s - starts[c, site]
        rel_first = s - starts[c, 0]
        vi = v[i]
        kmh = vi * 3.6
        b = math.floor((rel_first - prof_lo_m) / prof_bin_m)
        if b >= 0 and b < nb:  # False where rel is NaN
            flat = c * nb + int(b)
            speed_sum[flat] += vi
            speed_n[flat] += 1.0
        if rel >= 0.0 and rel < bump_length_m and kmh > FF[FF_BUMP_KMH, g]:
            FF[FF_BUMP_KMH, g] = kmh
        if (
            rf
            and FI[FI_EQUIPPED, g] != 0
            and rel >= 0.0
            and rel <= zone_len[c, site]
            and kmh > FF[FF_ZONE_KMH, g]
        ):
            FF[FF_ZONE_KMH, g] = kmh
        vp = FF[FF_V_PREV, g]
        a = 0.0 if math.isnan(vp) else (vi - vp) / dt_s
        FF[FF_V_PREV, g] = vi
        hard = a < -hard_mps2
        if hard and FI[FI_HARD_NOW, g] == 0:
            events += 1
            FI[FI_HARD_ANY, g] = 1
        FI[FI_HARD_NOW, g] = 1 if hard else 0
        if math.isnan(FF[FF_ALONG0, g]):
            FF[FF_ALONG0, g] = s
        row = FI[FI_ROW, g]
        if not rf or row < 0:
            continue
        present += 1
        if not idle[row]:
            busy += 1
        dx = xi - x0
        dy = xy[2 * i + 1] - y0
        rx = dx * ch + dy * sh
        ry = -dx * sh + dy * ch
        lane = 0
        best = abs(ry - lanes_y[0])
        for m in range(1, n_lanes):
            d = abs(ry - lanes_y[m])
            if d < best:
                best = d
                lane = m
        PF[PF_X, row] = rx
        PF[PF_SPEED, row] = vi
        driven = s - FF[FF_ALONG0, g] if along_from_x else odo[i]
        PF[PF_ODO, row] = PF[PF_ODO_SCALE, row] * driven
        PF[PF_REL, row] = rel
        PI[PI_LANE, row] = lane
        PI[PI_ABSENT, row] = 0
    return events, present, busy


@_jit
def commands(
    limit_mps: Any,
    rsu_id: Any,
    zone_ids: Any,
    zone_speed_mps: Any,
    release_below_mps: float,
    tol_mps: float,
    rise_mps: float,
    PF: Any,
    PI: Any,
    FF: Any,
    FI: Any,
    out_row: Any,
    out_speed: Any,
) -> int:
    """The limiter commands of this tick and the IVU's book-keeping, per present row.

    A row is *limited* when its limit :math:`L` is below ``release_below_mps``;
    SUMO's maximum speed is then :math:`L`, else the vehicle type's own
    maximum. A command goes out (rows ``out_row``, speeds ``out_speed``;
    returns how many) when the target is below the one SUMO has by more than
    ``tol_mps``, when the limit is lifted, and when a rising limit has risen
    by at least ``rise_mps`` since the last command: SUMO's maximum speed is
    then never above the IVU's limit, and at most ``rise_mps`` below it while
    the limit rises.

    Book-keeping (fleet tables): limited at all, lowest limit [km/h], limited
    now, where the hold ended and where the limit was lifted (relative to the
    bump site [m]), and the number of times it was lifted. The *hold* is the
    limit at the binding zone's speed (``rsu_id``: the controller's binding
    RSU per row; ``zone_ids``/``zone_speed_mps``: each RSU's zone speed, as
    its payload announces it); it ends when the limit first rises above that
    speed (the controller lets the vehicle up to the bump's bound once its
    belief puts it past the zone's end but for the zone-speed risk), or is
    lifted. Both are reset when the limit is lifted (one per zone served).
    """
    n = 0
    n_zones = zone_ids.shape[0]
    for row in range(PI.shape[1]):
        if PI[PI_ABSENT, row] != 0:
            continue
        g = PI[PI_GI, row]
        lim = limit_mps[row]
        limited = lim < release_below_mps
        target = lim if limited else PF[PF_TYPE_MAX, row]
        d = target - PF[PF_COMMANDED, row]
        if d < -tol_mps or (d > tol_mps and (not limited or d >= rise_mps)):
            out_row[n] = row
            out_speed[n] = target
            n += 1
            PF[PF_COMMANDED, row] = target
        rel = PF[PF_REL, row]
        was = FI[FI_LIMITED_NOW, g] != 0
        if limited:
            FI[FI_LIMITED_ANY, g] = 1
            if lim * 3.6 < FF[FF_MIN_LIMIT_KMH, g]:
                FF[FF_MIN_LIMIT_KMH, g] = lim * 3.6
            vz = math.nan
            for z in range(n_zones):
                if zone_ids[z] == rsu_id[row]:
                    vz = zone_speed_mps[z]
            if lim <= vz + HOLD_TOL_MPS:
                PI[PI_HELD, row] = 1
            elif PI[PI_HELD, row] != 0 and PI[PI_RELEASE_SEEN, row] == 0:
                FF[FF_RELEASE_START_M, g] = rel
                PI[PI_RELEASE_SEEN, row] = 1
        elif was:
            if PI[PI_HELD, row] != 0 and PI[PI_RELEASE_SEEN, row] == 0:
                FF[FF_RELEASE_START_M, g] = rel  # lifted straight from the hold
            FF[FF_RELEASED_AFTER_M, g] = rel
            FI[FI_EPISODES, g] += 1
            PI[PI_HELD, row] = 0
            PI[PI_RELEASE_SEEN, row] = 0
        FI[FI_LIMITED_NOW, g] = 1 if limited else 0
    return n


@_jit
def beacon_mask(time_s: float, dt_s: float, rate_hz: float, phases_s: Any, enabled: Any) -> int:
    """Bit ``r`` set for each enabled RSU ``r`` that beacons in the tick ending at ``time_s``.

    RSU :math:`r` sends when :math:`\\lfloor (t - \\phi_r) f \\rfloor \\ne
    \\lfloor (t - \\Delta t - \\phi_r) f \\rfloor` (phase :math:`\\phi_r` [s],
    rate :math:`f` [Hz]): at most one beacon per RSU per tick. At most 62 RSUs.
    """
    mask = 0
    for r in range(phases_s.shape[0]):
        ph = phases_s[r]
        if enabled[r] and math.floor((time_s - ph) * rate_hz) != math.floor(
            (time_s - dt_s - ph) * rate_hz
        ):
            mask |= 1 << r
    return mask
