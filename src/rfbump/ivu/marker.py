"""The marker's pass detector: where a vehicle passed a short-range marker, from its frames.

A marker is a low-power transmitter beside the road, aimed across it, a
known distance before a zone; its frames (50-100 a second) say which RSU's
zone it belongs to and how far past it the zone starts. Its RSSI rises and
falls within a few metres as a vehicle passes, and the place of the peak,
carried by odometry, is a position fix.

The detector runs on the frame stream, before the controller (the radio
layer of the IVU calls :func:`frame` for every marker frame and
:func:`tick` once per controller tick; the simulator does the same with its
simulated frames). Per vehicle it follows up to :data:`SLOTS` markers at
once (two carriageways' marker groups can stand a few metres apart), each:

- the RSSI, smoothed over distance with an exponential of length
  :data:`SMOOTH_M` (:math:`\\bar r \\leftarrow \\bar r + (1 - e^{-\\Delta s/L})(r - \\bar r)`);
- its maximum, and the odometer there less the smoother's lag (:math:`L`);
- a pass is confirmed once the vehicle is :data:`CONFIRM_M` past the
  maximum and the smoothed RSSI, having risen :data:`DROP_DB` into it, has
  fallen :data:`DROP_DB` under it;
- the fix is the vertex of a parabola fitted by least squares to the frames
  within :data:`FIT_DB` of the maximum and :data:`FIT_M` of its place (the
  pattern of a beam aimed across the road is, in dB, close to quadratic in
  the along-road offset near its peak: :math:`12(\theta/\theta_3)^2` with
  :math:`\theta \approx u/l`); every frame there counts, not only the one
  that happened to fade least. Too few frames, or no peak in the fit, and the
  maximum's place is the fix. That marker is then not followed again until
  another has been, or the vehicle is :data:`FORGET_M` further on.

State: array ``MK`` of shape ``(n, SLOTS, MK_ROWS + 2 * RING)`` (:func:`init`):
per slot the scalars, then the last :data:`RING` frames' odometer and RSSI.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from rfbump.jit import jit_inline

#: Smoothing length [m], confirmation distance [m], drop [dB], and how far a
#: confirmed marker is ignored [m]; frames needed before a maximum counts.
SMOOTH_M = 2.0
CONFIRM_M = 10.0
DROP_DB = 8.0
FORGET_M = 200.0
MIN_FRAMES = 4

#: The parabola's frames: within this of the maximum [dB] and of its place [m].
FIT_DB = 10.0
FIT_M = 20.0
#: Frames kept for the fit, and markers followed at once (two carriageways' marker
#: groups, four transmitters, can stand within metres of each other).
RING = 96
SLOTS = 6

(MK_ID, MK_SMOOTH, MK_MAX, MK_MAX_ODO, MK_LAST_ODO, MK_FRAMES, MK_DONE_ID, MK_DONE_ODO,
 MK_LOW) = range(9)  # fmt: skip
MK_ROWS = 9


def init(n: int) -> npt.NDArray[np.float64]:
    """Detector state for ``n`` vehicles: following no marker."""
    mk = np.full((n, SLOTS, MK_ROWS + 2 * RING), np.nan)
    mk[:, :, MK_ID] = -1.0
    mk[:, :, MK_DONE_ID] = -1.0
    mk[:, :, MK_FRAMES] = 0.0
    return mk


@jit_inline
def _slot(MK: Any, i: int, marker_id: int, odo_m: float) -> int:
    """The slot following ``marker_id`` (-2: passed lately, ignore; else a free or the oldest)."""
    oldest = 0
    when = math.inf
    for q in range(SLOTS):
        if MK[i, q, MK_ID] == marker_id:
            return q
        if MK[i, q, MK_DONE_ID] == marker_id and odo_m - MK[i, q, MK_DONE_ODO] < FORGET_M:
            return -2
    for q in range(SLOTS):
        if MK[i, q, MK_ID] < 0:
            return q
        last = MK[i, q, MK_LAST_ODO]
        if last < when:
            oldest, when = q, last
    return oldest


@jit_inline
def frame(MK: Any, i: int, marker_id: int, rssi_dbm: float, odo_m: float) -> None:
    """One marker frame heard by vehicle ``i`` at odometer ``odo_m``."""
    q = _slot(MK, i, marker_id, odo_m)
    if q == -2:
        return
    if marker_id != MK[i, q, MK_ID]:
        MK[i, q, MK_ID] = marker_id
        MK[i, q, MK_SMOOTH] = rssi_dbm
        MK[i, q, MK_MAX] = rssi_dbm
        MK[i, q, MK_MAX_ODO] = odo_m
        MK[i, q, MK_LAST_ODO] = odo_m
        MK[i, q, MK_FRAMES] = 1.0
        MK[i, q, MK_LOW] = rssi_dbm
        MK[i, q, MK_ROWS] = odo_m
        MK[i, q, MK_ROWS + RING] = rssi_dbm
        return
    slot = int(MK[i, q, MK_FRAMES]) % RING
    MK[i, q, MK_ROWS + slot] = odo_m
    MK[i, q, MK_ROWS + RING + slot] = rssi_dbm
    ds = max(odo_m - MK[i, q, MK_LAST_ODO], 0.0)
    a = 1.0 - math.exp(-ds / SMOOTH_M)  # the exponential's weight over distance
    sm = MK[i, q, MK_SMOOTH] + a * (rssi_dbm - MK[i, q, MK_SMOOTH])
    MK[i, q, MK_SMOOTH] = sm
    MK[i, q, MK_LAST_ODO] = odo_m
    MK[i, q, MK_FRAMES] += 1.0
    if sm > MK[i, q, MK_MAX]:
        MK[i, q, MK_MAX] = sm
        MK[i, q, MK_MAX_ODO] = odo_m - SMOOTH_M  # less the smoother's lag
    elif sm < MK[i, q, MK_LOW] and MK[i, q, MK_MAX] - sm < DROP_DB:
        MK[i, q, MK_LOW] = sm  # the lowest level before the fall


@jit_inline
def tick(MK: Any, i: int, odo_m: float) -> tuple[int, float]:
    """At a controller tick: a confirmed pass as ``(marker id, odometer at it)``, else (-1, NaN).

    At most one pass a tick (the others wait for the next tick).
    """
    for q in range(SLOTS):
        mid = int(MK[i, q, MK_ID])
        if mid < 0 or MK[i, q, MK_FRAMES] < MIN_FRAMES:
            continue
        past = odo_m - MK[i, q, MK_MAX_ODO]
        # A peak: the smoothed RSSI rose DROP_DB into its maximum and fell DROP_DB from it.
        rose = MK[i, q, MK_MAX] - MK[i, q, MK_LOW] >= DROP_DB
        fallen = MK[i, q, MK_SMOOTH] <= MK[i, q, MK_MAX] - DROP_DB
        if past >= CONFIRM_M and rose and fallen:
            fix = _vertex(MK, i, q)
            MK[i, q, MK_DONE_ID] = mid
            MK[i, q, MK_DONE_ODO] = odo_m
            MK[i, q, MK_ID] = -1.0
            MK[i, q, MK_FRAMES] = 0.0
            return mid, fix
        if odo_m - MK[i, q, MK_LAST_ODO] > FORGET_M:
            MK[i, q, MK_ID] = -1.0  # out of earshot without a pass
            MK[i, q, MK_FRAMES] = 0.0
    return -1, math.nan


@jit_inline
def _fit(
    MK: Any,
    i: int,
    q: int,
    x0: float,
    level: float,
    c0: float,
    c1: float,
    c2: float,
    cut_db: float,
) -> tuple[float, float, float, int]:
    """Least-squares parabola :math:`r = c_0 + c_1 x + c_2 x^2` through the frames near x0.

    Frames within :data:`FIT_M` of ``x0`` and above ``level``, less those more
    than ``cut_db`` under the previous fit (``c0, c1, c2``: deep fades, whose
    dB values would pull the vertex; no cut when ``cut_db`` is infinite).
    """
    n = min(int(MK[i, q, MK_FRAMES]), RING)
    s0 = s1 = s2 = s3 = s4 = t0 = t1 = t2 = 0.0
    used = 0
    for j in range(n):
        x = MK[i, q, MK_ROWS + j] - x0
        r = MK[i, q, MK_ROWS + RING + j]
        if abs(x) > FIT_M or r < level:
            continue
        if r < c0 + c1 * x + c2 * x * x - cut_db:
            continue
        x2 = x * x
        s0 += 1.0
        s1 += x
        s2 += x2
        s3 += x2 * x
        s4 += x2 * x2
        t0 += r
        t1 += r * x
        t2 += r * x2
        used += 1
    det = s0 * (s2 * s4 - s3 * s3) - s1 * (s1 * s4 - s3 * s2) + s2 * (s1 * s3 - s2 * s2)
    if used < 6 or abs(det) < 1e-12:
        return math.nan, math.nan, math.nan, used
    # Cramer's rule.
    a0 = (t0 * (s2 * s4 - s3 * s3) - s1 * (t1 * s4 - s3 * t2) + s2 * (t1 * s3 - s2 * t2)) / det
    a1 = (s0 * (t1 * s4 - s3 * t2) - t0 * (s1 * s4 - s3 * s2) + s2 * (s1 * t2 - t1 * s2)) / det
    a2 = (s0 * (s2 * t2 - t1 * s3) - s1 * (s1 * t2 - t1 * s2) + t0 * (s1 * s3 - s2 * s2)) / det
    return a0, a1, a2, used


@jit_inline
def _vertex(MK: Any, i: int, q: int) -> float:
    """The parabola's vertex through the frames near the maximum (the module docstring)."""
    x0 = MK[i, q, MK_MAX_ODO]
    level = MK[i, q, MK_MAX] - FIT_DB
    _c0, c1, c2, _used = _fit(MK, i, q, x0, level, 0.0, 0.0, 0.0, math.inf)
    if math.isnan(c2) or c2 >= 0.0:
        return float(x0)
    v = -c1 / (2.0 * c2)
    if abs(v) > FIT_M / 2.0:
        return float(x0)
    return float(x0 + v)
