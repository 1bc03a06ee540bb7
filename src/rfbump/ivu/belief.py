"""One belief per RSU: where its pole is on the vehicle's odometer, on a moving grid.

For each RSU a vehicle hears, the IVU keeps a belief over one static
quantity, :math:`p`, the odometer reading at which the vehicle is (or was)
level with the RSU's pole, under two hypotheses :math:`h`: the vehicle
travels the carriageway the RSU serves (:math:`h = 0`, the zone lies
``offset`` past the pole) or the other one (:math:`h = 1`, the zone is not
ahead of it). Odometry is the motion model: with :math:`s` the odometer
now, the vehicle is :math:`u = s - p` past the pole in the served direction
(:math:`u = p - s` under :math:`h = 1`), and :math:`p` does not move.

The belief under each hypothesis is a histogram of :data:`CELLS` cells over
:math:`p` (origin ``g0``, width ``dg``), regridded onto the part that holds
its mass as it narrows (:func:`regrid`), and a weight :math:`w_h`. Every
sensor is a likelihood over the cells:

RSSI (:func:`rssi_update`)
    The frame's RSSI against the site's surveyed profile :math:`\\mu_h(u)`
    (:mod:`rfbump.ivu.sitetable`). The deviation :math:`r = y - \\mu_h(u)`
    is the receiver's own offset (its antenna, mounting and calibration
    against the survey's: constant over a pass), a shadowing term correlated
    along the road and white fading, :math:`r_t = b + a_t + w_t`,
    :math:`a_t = \\rho a_{t-1} + \\sqrt{1-\\rho^2}\\,\\sigma_s z`,
    :math:`\\rho = e^{-\\Delta s/d_c}`, :math:`b \\sim N(0, \\sigma_b^2)`. Each cell
    runs the Kalman filter of :math:`(a, b)` on its own residuals (the gain
    and covariance are the same for every cell, only the means
    :math:`(m_j, n_j)` differ), so neither correlated shadowing nor an offset
    counts once per frame:

    .. math::
        e_j = r_j - \\rho m_j - n_j, \\quad S_j = \\rho^2 P_{aa} + \\sigma_s^2 (1-\\rho^2)
              + 2\\rho P_{ab} + P_{bb} + \\sigma_f^2 + \\sigma_\\mu^2(u_j), \\quad
        L_j \\propto S_j^{-1/2} \\left(1 + \\frac{e_j^2}{\\nu S_j}\\right)^{-(\\nu+1)/2}

    a Student-t of :data:`NU` degrees of freedom, robust to a blocked or
    deeply faded frame, raised to a power :math:`\\beta \\le 1` (tempered).
Silence (:func:`silence_update`, :func:`never_heard_update`)
    No frame from the RSU although a cell's profile says it would be heard:
    that cell's probability falls with the chance of missing the frame (the
    road before first hearing counts once, at its strongest point).
Marker fix (:func:`fix_update`)
    The marker's pass detector says the vehicle was level with the marker
    at odometer :math:`s_f`, within :math:`\\sigma_f`: a Student-t
    likelihood of :math:`s_f - p - c_h` (:math:`c_h` the marker's offset
    from the pole under hypothesis :math:`h`), after the belief and the
    carriageway's weights are mixed with the chance that RSSI misled them
    (:func:`fix_window`, :func:`doubt`).

GNSS is a separate Kalman filter per RSU (:func:`gnss_update`: the zone
start on the odometer, the odometer's scale error and the receiver's
wandering bias), fused
with the grid where they agree (:func:`product_quantile`).

Every function works on one (vehicle, slot, hypothesis) of arrays laid out
as in :mod:`rfbump.ivu.slots`; none allocates. Equations are beside their
lines; the decisions (which slot, when to brake) are the kernel's.

Sources: grid-based Bayesian filtering (Arulampalam et al., "A tutorial on
particle filters for online nonlinear/non-Gaussian Bayesian tracking", IEEE
Trans. Signal Processing 50(2), 2002, sec. IV-B); Gudmundson's correlation
model (Electronics Letters 27(23), 1991); the Student-t as a robust
measurement model (Roth et al., "Robust Bayesian filtering with Student's
t", 2013); Kalman filter (Bar-Shalom et al., 2001, ch. 5).
"""

from __future__ import annotations

import math
from typing import Any

from rfbump.ivu import sitetable as st
from rfbump.jit import bits_float, float_bits, jit_inline, jit_leaf

#: Cells of each belief's histogram.
CELLS = 32
#: Student-t degrees of freedom of the RSSI and fix likelihoods.
NU = 3.0
#: Mass below which the tails are cut when the grid is narrowed.
TAIL_MASS = 1e-10
#: Smallest cell [m].
MIN_CELL_M = 0.2
#: The scratch a tick needs [entries]: 3 CELLS for a regrid (or a grid saved), then 3
#: CELLS for the RSSI update (from :data:`SCRATCH_RSSI`).
SCRATCH_CELLS = 6 * CELLS
SCRATCH_RSSI = 3 * CELLS
#: A position fix's tail (share and width against its deviation), its gross-error
#: probability and the span it may then fall in [m]. The marker's pass detector
#: in the simulator (100 Hz, 40 degrees), 2,000 passes at highway speeds: robust
#: deviation 0.40 m, 99 % within 1.6 m, the worst 2.2 m.
FIX_TAIL = 0.03
FIX_TAIL_SCALE = 4.0
FIX_GROSS = 1e-5
FIX_GROSS_SPAN_M = 1000.0
#: Least likelihood a silence gives a cell (an RSU unheard is never proof).
SILENCE_FLOOR = 1e-4
#: How often the belief from RSSI is wrong beyond its own tails (a site drifted
#: since its survey, a profile it does not describe): at a fix, below this a
#: fix is believed against it (:func:`fix_window`).
RSSI_FAILURE = 1e-3

# Per-hypothesis scalars (array HF, shape (n, K, 2, HF_ROWS)).
HF_ALIVE, HF_LOGW, HF_G0, HF_DG, HF_P, HF_LAST_ODO, HF_PAB, HF_PBB = range(8)
HF_ROWS = 8
# The cells' means (array GM, shape (n, K, 2, 2 CELLS)): the shadowing's in cells
# 0..CELLS-1, the receiver offset's in CELLS..2 CELLS-1 [dB].

_TAB_N = round((st.U_LAST_M - st.U_FIRST_M) / st.U_STEP_M) + 1


@jit_inline
def profile_at(tab: Any, row: int, h: int, u: float) -> tuple[float, float]:
    """(mean, sd) of RSU table row ``row``'s profile for hypothesis ``h`` at offset ``u``."""
    pos = (u - st.U_FIRST_M) / st.U_STEP_M
    if pos <= 0.0:
        return tab[row, h, st.T_MEAN, 0], tab[row, h, st.T_SD, 0]
    if pos >= _TAB_N - 1:
        return tab[row, h, st.T_MEAN, _TAB_N - 1], tab[row, h, st.T_SD, _TAB_N - 1]
    j = int(pos)
    f = pos - j
    m = tab[row, h, st.T_MEAN, j] * (1.0 - f) + tab[row, h, st.T_MEAN, j + 1] * f
    s = tab[row, h, st.T_SD, j] * (1.0 - f) + tab[row, h, st.T_SD, j + 1] * f
    return m, s


_LN2 = 0.6931471805599453
_INV_LN2 = 1.4426950408889634
#: ln 2 in two parts (Cody and Waite): ``n * _LN2_HI`` is exact for the ``n`` used here.
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_SQRT2 = 1.4142135623730951
_MANTISSA = 0x000FFFFFFFFFFFFF
_ONE_BITS = 0x3FF0000000000000


@jit_inline
def pow_neg(x: float, beta: float) -> float:
    """:math:`x^{-\\beta}` for :math:`x \\ge 0`, within a few ulp of ``x ** -beta``.

    The RSSI update takes one per cell and frame, and libm's ``pow`` (a call
    LLVM cannot inline) was a quarter of a drawn site's evaluation
    (``perf``). Here: :math:`x = m\\,2^e` from the bits, :math:`\\ln m` by
    the series of :math:`2\\,\\mathrm{atanh}((m-1)/(m+1))` on
    :math:`m \\in [1/\\sqrt 2, \\sqrt 2]`, then :math:`e^y = 2^n e^r`,
    :math:`|r| \\le \\ln 2 / 2`, by Taylor's series to :math:`r^{12}`:
    arithmetic only, so it inlines (``benchmarks/bench_ivu.py`` measures
    both). Every branch returns a constant: a call to ``**`` on a rare path
    made the common one about five times slower (16 against 3 ns a value).
    Zero gives infinity, infinity zero, a negative or NaN ``x`` NaN; a result
    past :math:`e^{709}` is infinite and one below :math:`e^{-708}` (under
    1e-307) is 0.
    """
    if not (x > 0.0 and x < math.inf):
        return math.inf if x == 0.0 else (0.0 if x == math.inf else math.nan)
    b = float_bits(x)
    e = ((b >> 52) & 0x7FF) - 1023
    if e == -1023:  # subnormal: scaled by 2^54 into the normal range
        b = float_bits(x * 18014398509481984.0)
        e = ((b >> 52) & 0x7FF) - 1023 - 54
    m = bits_float((b & _MANTISSA) | _ONE_BITS)  # in [1, 2)
    if m > _SQRT2:
        m *= 0.5
        e += 1
    z = (m - 1.0) / (m + 1.0)  # |z| < 0.172
    z2 = z * z
    ln_m = (
        2.0 * z * (1.0 + z2 * (1.0 / 3.0 + z2 * (1.0 / 5.0 + z2 * (1.0 / 7.0 + z2 * (1.0 / 9.0
        + z2 * (1.0 / 11.0 + z2 * (1.0 / 13.0 + z2 * (1.0 / 15.0 + z2 / 17.0))))))))
    )  # fmt: skip
    y = -beta * (e * _LN2 + ln_m)
    if not y < 709.0:
        return math.inf
    if not y > -708.0:
        return 0.0
    n = math.floor(y * _INV_LN2 + 0.5)
    r = (y - n * _LN2_HI) - n * _LN2_LO
    p = 1.0 + r * (1.0 + r * (1.0 / 2.0 + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0
        + r * (1.0 / 720.0 + r * (1.0 / 5040.0 + r * (1.0 / 40320.0 + r * (1.0 / 362880.0
        + r * (1.0 / 3628800.0 + r * (1.0 / 39916800.0 + r / 479001600.0)))))))))))  # fmt: skip
    return float(p * bits_float((int(n) + 1023) << 52))


@jit_inline
def init_grid(
    HF: Any, GP: Any, GM: Any, i: int, k: int, h: int, lo: float, hi: float, logw: float,
    offset_sd_db: float,
) -> None:  # fmt: skip
    """A uniform belief over :math:`p \\in [lo, hi]` with log-weight ``logw``.

    The receiver's offset starts at its prior, :math:`N(0, \\sigma_b^2)`.
    """
    dg = max((hi - lo) / CELLS, MIN_CELL_M)
    HF[i, k, h, HF_ALIVE] = 1.0
    HF[i, k, h, HF_LOGW] = logw
    HF[i, k, h, HF_G0] = lo
    HF[i, k, h, HF_DG] = dg
    HF[i, k, h, HF_P] = 0.0
    HF[i, k, h, HF_PAB] = 0.0
    HF[i, k, h, HF_PBB] = offset_sd_db * offset_sd_db
    HF[i, k, h, HF_LAST_ODO] = math.nan
    for j in range(CELLS):
        GP[i, k, h, j] = 1.0 / CELLS
        GM[i, k, h, j] = 0.0
        GM[i, k, h, CELLS + j] = 0.0


@jit_inline
def rssi_update(
    HF: Any,
    GP: Any,
    GM: Any,
    i: int,
    k: int,
    h: int,
    s: float,
    y: float,
    tab: Any,
    row: int,
    shadow_db: float,
    fade_db: float,
    decorr_m: float,
    beta: float,
    tmp: Any,
) -> float:
    """Update with one frame's RSSI ``y`` [dBm] at odometer ``s``; returns the log evidence.

    The likelihood is tempered, :math:`L_j^\\beta` (:math:`0 < \\beta \\le 1`):
    what the profile and noise model leave out (the lanes' differences near
    the pole, the survey's own error, correlation beyond the exponential's)
    makes each frame worth less than the model says; a power posterior is
    the standard guard against a likelihood known to be too sharp.
    The grid is left unnormalized by the constant factor the log evidence
    (log of the sum of the updated cells, the prior summing to 1) carries;
    :func:`normalize` divides it out. ``tmp``: scratch of :data:`SCRATCH_CELLS`
    cells; the update uses its last three (:data:`SCRATCH_RSSI` on), not the
    first three that hold a grid saved or resampled around it.
    """
    last = HF[i, k, h, HF_LAST_ODO]
    # rho = exp(-|ds| / d_c): the shadowing's correlation since the last frame.
    rho = 0.0 if math.isnan(last) else math.exp(-abs(s - last) / decorr_m)
    # Predict: P_aa- = rho^2 P_aa + sigma_s^2 (1 - rho^2), P_ab- = rho P_ab, P_bb- = P_bb.
    paa = rho * rho * HF[i, k, h, HF_P] + shadow_db * shadow_db * (1.0 - rho * rho)
    pab = rho * HF[i, k, h, HF_PAB]
    pbb = HF[i, k, h, HF_PBB]
    s_base = paa + 2.0 * pab + pbb + fade_db * fade_db  # H P- H' + sigma_f^2, H = [1, 1]
    ka = (paa + pab) / s_base  # K = P- H' / S
    kb = (pab + pbb) / s_base
    g0 = HF[i, k, h, HF_G0]
    dg = HF[i, k, h, HF_DG]
    sign = 1.0 if h == 0 else -1.0
    # Three passes over the cells, through the scratch: the innovations, then the
    # likelihoods (arithmetic only: the cells' pow_neg overlap, where in one loop
    # with the profile's lookups each waited for the last), then the update.
    x_of = SCRATCH_RSSI
    e_of = SCRATCH_RSSI + CELLS
    w_of = SCRATCH_RSSI + 2 * CELLS
    for j in range(CELLS):
        p = g0 + (j + 0.5) * dg
        mu, sd = profile_at(tab, row, h, sign * (s - p))  # u = s - p (h = 0), p - s (h = 1)
        e = (y - mu) - rho * GM[i, k, h, j] - GM[i, k, h, CELLS + j]  # e_j = r_j - rho m_j - n_j
        var = s_base + sd * sd  # S_j
        t1 = 1.0 + e * e / (NU * var)
        tmp[x_of + j] = t1 * t1 * math.sqrt(var)
        tmp[e_of + j] = e
        tmp[w_of + j] = t1
    for j in range(CELLS):
        # Student-t (nu = 3), tempered: L^beta = ((1 + t)^2 sqrt(S_j))^-beta
        tmp[x_of + j] = pow_neg(tmp[x_of + j], beta)
    total = 0.0
    for j in range(CELLS):
        b = GP[i, k, h, j] * tmp[x_of + j]
        GP[i, k, h, j] = b
        total += b
        # (m_j, n_j) <- (rho m_j, n_j) + w K e_j, with the Student-t's weight
        # w = 1 / (1 + t) of the frame: an outlier (a blocked frame) moves them little.
        wk = tmp[e_of + j] / tmp[w_of + j]
        GM[i, k, h, j] = rho * GM[i, k, h, j] + ka * wk
        GM[i, k, h, CELLS + j] = GM[i, k, h, CELLS + j] + kb * wk
    # P <- (I - K H) P-
    HF[i, k, h, HF_P] = paa - ka * (paa + pab)
    HF[i, k, h, HF_PAB] = pab - ka * (pab + pbb)
    HF[i, k, h, HF_PBB] = pbb - kb * (pab + pbb)
    HF[i, k, h, HF_LAST_ODO] = s
    return math.log(total) if total > 0.0 else -745.0


@jit_inline
def silence_update(
    HF: Any,
    GP: Any,
    GM: Any,
    i: int,
    k: int,
    h: int,
    s: float,
    tab: Any,
    row: int,
    shadow_db: float,
    fade_db: float,
    detect_dbm: float,
) -> float:
    r"""Update with the RSU's silence: no frame heard from it at odometer ``s``.

    A cell whose profile puts the RSSI well above what the receiver detects
    is unlikely to go unheard: :math:`L_j = 1 - \Phi((\mu_h(u_j) - d)/\sigma_j)`,
    :math:`\sigma_j^2 = \sigma_s^2 + \sigma_f^2 + P_{bb} + \sigma_\mu^2(u_j)` (the
    profile raised by the cell's offset estimate), floored at
    :data:`SILENCE_FLOOR` (a truck in the way, a fault: silence is never
    proof). The caller spaces these updates by the shadowing's decorrelation,
    since silences close together are one event. Returns the log evidence.
    """
    g0 = HF[i, k, h, HF_G0]
    dg = HF[i, k, h, HF_DG]
    base = shadow_db * shadow_db + fade_db * fade_db + HF[i, k, h, HF_PBB]
    sign = 1.0 if h == 0 else -1.0
    total = 0.0
    for j in range(CELLS):
        mu, sd = profile_at(tab, row, h, sign * (s - (g0 + (j + 0.5) * dg)))
        mu += GM[i, k, h, CELLS + j]  # the offset as this cell has learnt it
        z = (mu - detect_dbm) / math.sqrt(2.0 * (base + sd * sd))
        miss = max(0.5 * math.erfc(z), SILENCE_FLOOR)  # 1 - Phi
        b = GP[i, k, h, j] * miss
        GP[i, k, h, j] = b
        total += b
    return math.log(total) if total > 0.0 else -745.0


@jit_leaf
def never_heard_update(
    HF: Any,
    GP: Any,
    i: int,
    k: int,
    h: int,
    s_now: float,
    reach_m: float,
    step_m: float,
    tab: Any,
    row: int,
    shadow_db: float,
    fade_db: float,
    detect_dbm: float,
) -> float:
    r"""Update with the road before first hearing: unheard over ``reach_m`` behind ``s_now``.

    Those silences are not independent: a receiver weaker than the survey's,
    an RSU that has lost power, a shadow that lasts, hold all along. So the
    whole silent stretch counts once, as the miss at its point where the
    cell's profile was strongest (the least a fully correlated offset can
    explain away): :math:`L_j = 1 - \Phi((\max_m \mu_h(u_{jm}) - d)/\sigma_j)`,
    :math:`\sigma_j^2 = \sigma_s^2 + \sigma_f^2 + P_{bb} + \sigma_\mu^2`, floored at
    :data:`SILENCE_FLOOR`, over points ``step_m`` apart. Returns the log evidence.
    """
    g0 = HF[i, k, h, HF_G0]
    dg = HF[i, k, h, HF_DG]
    base = shadow_db * shadow_db + fade_db * fade_db + HF[i, k, h, HF_PBB]
    sign = 1.0 if h == 0 else -1.0
    n = int(reach_m / step_m)
    total = 0.0
    for j in range(CELLS):
        p = g0 + (j + 0.5) * dg
        best = -math.inf
        best_sd = 0.0
        for m in range(1, n + 1):
            mu, sd = profile_at(tab, row, h, sign * (s_now - m * step_m - p))
            if mu > best:
                best = mu
                best_sd = sd
        if best == -math.inf:
            continue
        z = (best - detect_dbm) / math.sqrt(2.0 * (base + best_sd * best_sd))
        miss = max(0.5 * math.erfc(z), SILENCE_FLOOR)  # 1 - Phi
        b = GP[i, k, h, j] * miss
        GP[i, k, h, j] = b
        total += b
    return math.log(total) if total > 0.0 else -745.0


@jit_inline
def unseen_update(
    HF: Any, GP: Any, i: int, k: int, h: int, lo: float, hi: float, miss: float
) -> float:
    """The marker not yet passed: no fix though the pole may be in ``(lo, hi]``.

    A cell whose pole would have put the marker's confirmed pass behind the
    vehicle by now is as likely as a missed pass: its probability is
    multiplied by ``miss`` (the detector's miss rate); a cell partly in the
    span takes its share. The caller applies it to the grid as it is at each
    use and undoes it after (the span grows with the odometer; folded into the
    grid once per stretch, resampling would smear it back). Returns the log
    evidence.
    """
    g0 = HF[i, k, h, HF_G0]
    dg = HF[i, k, h, HF_DG]
    total = 0.0
    for j in range(CELLS):
        a = g0 + j * dg
        cover = (min(hi, a + dg) - max(lo, a)) / dg
        b = GP[i, k, h, j]
        if cover > 0.0:
            b *= 1.0 - min(cover, 1.0) * (1.0 - miss)
            GP[i, k, h, j] = b
        total += b
    return math.log(total) if total > 0.0 else -745.0


@jit_leaf
def fix_window(
    HF: Any, GP: Any, GM: Any, i: int, k: int, h: int, lo: float, hi: float, span_m: float,
    tmp: Any,
) -> None:  # fmt: skip
    """Before a fix: the belief over [lo, hi] only, mixed with the chance that it is wrong.

    A fix places :math:`p` within metres, the belief from RSSI within tens:
    the belief is moved onto the fix's window (its mass outside dropped: the
    fix's gross-error floor would leave it below any risk weighed) and mixed
    with :data:`RSSI_FAILURE` of a uniform belief over ``span_m`` (where the
    pole could be at all), so that a fix far from a confidently wrong RSSI
    belief (a drifted site, a survey gone stale) is still believed. The cells
    then sum to the prior's share of the window.
    """
    m_in = mass_between(HF, GP, i, k, h, lo, hi)
    _resample(HF, GP, GM, i, k, h, lo, hi, tmp)  # (normalized within the window)
    dg = HF[i, k, h, HF_DG]
    flat = RSSI_FAILURE * dg / max(span_m, dg)
    for j in range(CELLS):
        GP[i, k, h, j] = (1.0 - RSSI_FAILURE) * m_in * GP[i, k, h, j] + flat


@jit_inline
def doubt(HF: Any, i: int, k: int) -> None:
    r"""Before a fix: the carriageway's weights mixed with the chance that RSSI got them wrong.

    The weights :math:`w_h` come from RSSI as the position belief does, and are
    as wrong when it is (:data:`RSSI_FAILURE`, as in :func:`fix_window`): then
    the carriageway is at its prior, even. :math:`w_0 \leftarrow (1 - f) w_0 + f / 2`
    (when both hypotheses are still held).
    """
    if HF[i, k, 0, HF_ALIVE] <= 0 or HF[i, k, 1, HF_ALIVE] <= 0:
        return
    w = (1.0 - RSSI_FAILURE) * math.exp(HF[i, k, 0, HF_LOGW]) + 0.5 * RSSI_FAILURE
    HF[i, k, 0, HF_LOGW] = math.log(w)
    HF[i, k, 1, HF_LOGW] = math.log(1.0 - w)


@jit_inline
def fix_update(
    HF: Any, GP: Any, i: int, k: int, h: int, s_fix: float, c: float, sigma_m: float
) -> float:
    """Update with a position fix: the vehicle was at :math:`p + c` at odometer ``s_fix``.

    For a marker :math:`c` is the marker's offset from the pole along the
    vehicle's travel under the hypothesis. The fix's error is a normal of
    deviation ``sigma_m`` for most passes and of :data:`FIX_TAIL_SCALE` times
    that for a share :data:`FIX_TAIL` of them (the pass detector's tail, as
    measured), with a floor for gross errors (anywhere within
    :data:`FIX_GROSS_SPAN_M`, :data:`FIX_GROSS` of the time). Returns the log
    evidence.
    """
    g0 = HF[i, k, h, HF_G0]
    dg = HF[i, k, h, HF_DG]
    wide = FIX_TAIL_SCALE * sigma_m
    inv_c = 1.0 / (2.0 * sigma_m * sigma_m)
    inv_w = 1.0 / (2.0 * wide * wide)
    root = math.sqrt(2.0 * math.pi)
    core = (1.0 - FIX_TAIL - FIX_GROSS) / (sigma_m * root)
    tail = FIX_TAIL / (wide * root)
    floor = FIX_GROSS / FIX_GROSS_SPAN_M
    total = 0.0
    for j in range(CELLS):
        e = s_fix - (g0 + (j + 0.5) * dg + c)
        e2 = e * e
        lik = core * math.exp(-e2 * inv_c) + tail * math.exp(-e2 * inv_w) + floor
        b = GP[i, k, h, j] * lik
        GP[i, k, h, j] = b
        total += b
    return math.log(total) if total > 0.0 else -745.0


@jit_inline
def normalize(GP: Any, i: int, k: int, h: int) -> float:
    """Scale the cells to sum to 1; returns the sum they had."""
    total = 0.0
    for j in range(CELLS):
        total += GP[i, k, h, j]
    if total > 0.0:
        inv = 1.0 / total
        for j in range(CELLS):
            GP[i, k, h, j] *= inv
    return total


@jit_inline
def cdf_at(HF: Any, GP: Any, i: int, k: int, h: int, p: float) -> float:
    """:math:`P(p' < p)` under the (normalized) histogram, uniform within each cell."""
    g0 = HF[i, k, h, HF_G0]
    dg = HF[i, k, h, HF_DG]
    x = (p - g0) / dg
    if x <= 0.0:
        return 0.0
    if x >= CELLS:
        return 1.0
    j = int(x)
    acc = 0.0
    for q in range(j):
        acc += GP[i, k, h, q]
    return float(acc + GP[i, k, h, j] * (x - j))


@jit_inline
def quantile(HF: Any, GP: Any, i: int, k: int, h: int, q: float) -> float:
    """The ``q``-quantile of :math:`p` (``q`` in [0, 1]), interpolated within a cell."""
    g0 = HF[i, k, h, HF_G0]
    dg = HF[i, k, h, HF_DG]
    if q <= 0.0:
        return float(g0)
    acc = 0.0
    for j in range(CELLS):
        b = GP[i, k, h, j]
        if acc + b >= q:
            frac = (q - acc) / b if b > 0.0 else 0.0
            return float(g0 + (j + frac) * dg)
        acc += b
    return float(g0 + CELLS * dg)


@jit_leaf
def _resample(
    HF: Any, GP: Any, GM: Any, i: int, k: int, h: int, lo: float, hi: float, tmp: Any
) -> None:
    """Move the belief onto ``CELLS`` cells over [lo, hi] (mass outside is dropped).

    The new cells' masses are differences of the old cumulative distribution
    at their edges (uniform within each old cell), so no mass is made or lost
    within [lo, hi]; the shadowing and offset means are interpolated. ``tmp``: scratch of
    3 CELLS.
    """
    g0 = HF[i, k, h, HF_G0]
    dg = HF[i, k, h, HF_DG]
    ndg = max((hi - lo) / CELLS, MIN_CELL_M)
    prev = cdf_at(HF, GP, i, k, h, lo)
    for j in range(CELLS):
        cur = cdf_at(HF, GP, i, k, h, lo + (j + 1) * ndg)
        tmp[j] = cur - prev
        prev = cur
        x = (lo + (j + 0.5) * ndg - g0) / dg - 0.5
        a = min(max(math.floor(x), 0), CELLS - 1)
        b = min(a + 1, CELLS - 1)
        f = min(max(x - a, 0.0), 1.0)
        tmp[CELLS + j] = GM[i, k, h, a] * (1.0 - f) + GM[i, k, h, b] * f
        tmp[2 * CELLS + j] = GM[i, k, h, CELLS + a] * (1.0 - f) + GM[i, k, h, CELLS + b] * f
    total = 0.0
    for j in range(CELLS):
        GP[i, k, h, j] = max(tmp[j], 0.0)
        GM[i, k, h, j] = tmp[CELLS + j]
        GM[i, k, h, CELLS + j] = tmp[2 * CELLS + j]
        total += GP[i, k, h, j]
    if total > 0.0:
        for j in range(CELLS):
            GP[i, k, h, j] /= total
    HF[i, k, h, HF_G0] = lo
    HF[i, k, h, HF_DG] = ndg


@jit_inline
def regrid(HF: Any, GP: Any, GM: Any, i: int, k: int, h: int, tmp: Any) -> bool:
    """Narrow the grid to where the mass is, keeping the tails above :data:`TAIL_MASS`.

    Only when the mass occupies less than half the grid (:func:`_resample`).
    Returns whether it regridded.
    """
    g0 = HF[i, k, h, HF_G0]
    dg = HF[i, k, h, HF_DG]
    lo_j = 0
    acc = 0.0
    for j in range(CELLS):
        acc += GP[i, k, h, j]
        if acc > TAIL_MASS:
            lo_j = j
            break
    hi_j = CELLS - 1
    acc = 0.0
    for j in range(CELLS - 1, -1, -1):
        acc += GP[i, k, h, j]
        if acc > TAIL_MASS:
            hi_j = j
            break
    used = hi_j - lo_j + 1
    if used * 2 > CELLS or dg <= MIN_CELL_M * 1.001:
        return False
    _resample(HF, GP, GM, i, k, h, g0 + (lo_j - 1) * dg, g0 + (hi_j + 2) * dg, tmp)
    return True


# --- GNSS ---------------------------------------------------------------------------
# Per slot (array GF, shape (n, K, GF_ROWS)): the state (z, d, b) -- the zone start on
# the odometer, the odometer's scale error, the receiver's bias along the axis -- and its
# covariance (upper triangle), the last epoch's time, epochs rejected and used, the time
# the filter last began to agree with its epochs, and since when epochs have been
# rejected in a row (NaN: none), and whether it has settled since it (re)started.
(GF_Z, GF_D, GF_B, GF_PZZ, GF_PZD, GF_PZB, GF_PDD, GF_PDB, GF_PBB, GF_T, GF_REJECTED,
 GF_ACCEPTED, GF_SINCE, GF_REJ_SINCE, GF_SETTLED) = range(15)  # fmt: skip
GF_ROWS = 15
#: The zone start's prior deviation before the first GNSS epoch [m].
GNSS_PRIOR_M = 1e4


@jit_inline
def gnss_reset(GF: Any, i: int, k: int) -> None:
    """No GNSS information for this slot yet."""
    for r in range(GF_ROWS):
        GF[i, k, r] = 0.0
    GF[i, k, GF_Z] = math.nan
    GF[i, k, GF_PZZ] = GNSS_PRIOR_M * GNSS_PRIOR_M
    GF[i, k, GF_T] = math.nan
    GF[i, k, GF_SINCE] = math.nan
    GF[i, k, GF_REJ_SINCE] = math.nan


@jit_inline
def _gnss_start(
    GF: Any, i: int, k: int, t: float, z_meas: float, along: float, sigma_w: float,
    sigma_b: float, sigma_d: float,
) -> None:  # fmt: skip
    """The filter from one epoch: z = y - d a - b with d, b at their priors (and correlated)."""
    vd = sigma_d * sigma_d
    vb = sigma_b * sigma_b
    GF[i, k, GF_Z] = z_meas
    GF[i, k, GF_D] = 0.0
    GF[i, k, GF_B] = 0.0
    GF[i, k, GF_PZZ] = along * along * vd + vb + sigma_w * sigma_w
    GF[i, k, GF_PZD] = -along * vd
    GF[i, k, GF_PZB] = -vb
    GF[i, k, GF_PDD] = vd
    GF[i, k, GF_PDB] = 0.0
    GF[i, k, GF_PBB] = vb
    GF[i, k, GF_T] = t
    GF[i, k, GF_ACCEPTED] = 1.0
    GF[i, k, GF_SINCE] = t
    GF[i, k, GF_REJ_SINCE] = math.nan
    GF[i, k, GF_SETTLED] = 0.0


@jit_leaf
def gnss_update(
    GF: Any,
    i: int,
    k: int,
    t: float,
    z_meas: float,
    along: float,
    sigma_w: float,
    sigma_b: float,
    tau_b: float,
    sigma_d: float,
    gate: float,
    fault_s: float,
) -> bool:
    """One GNSS epoch at time ``t``: ``z_meas`` = odometer at the fix less ``along``.

    ``along`` is how far past the zone start the fix puts the vehicle [m]
    (negative before it). State :math:`(z, d, b)`: the zone start on the
    odometer (static), the odometer's scale error :math:`d` (the odometer
    advances :math:`1 + d` metres a metre; prior deviation ``sigma_d``) and
    the receiver's bias along the axis, a first-order Gauss-Markov process
    (:math:`\\phi = e^{-\\Delta t/\\tau}`, stationary deviation :math:`\\sigma_b`).
    The odometer will read :math:`s - a(1 + d)` at the zone start, so

    .. math::
        y = s - a = z + a\\,d + b + w, \\qquad H = [1,\\ a,\\ 1],
        \\quad w \\sim N(0, \\sigma_w^2):

    far from the zone the odometer's scale error is a drift of the
    GNSS-less-odometer difference, not a bias; the filter learns it.

    Integrity (a receiver's multipath jumps, a spoofer's step): an epoch
    whose innovation is beyond ``gate`` standard deviations is not used
    (counted in ``GF_REJECTED``), so a jump moves nothing while it lasts;
    the filter counts as settled (:func:`gnss_settled`) once it has agreed
    with every epoch for ``fault_s``, longer than a jump lasts, so that it
    was not started on one, and stays so (an epoch rejected moved nothing,
    and an outage leaves its zone start where odometry carries it); epochs
    rejected for longer than ``fault_s`` in a row mean the filter itself is
    wrong: it starts again from the epoch, unsettled. An epoch already seen
    (the same time) is skipped. Returns whether the epoch was used.
    """
    if not math.isnan(GF[i, k, GF_T]) and t <= GF[i, k, GF_T]:
        return False
    if math.isnan(GF[i, k, GF_Z]):
        _gnss_start(GF, i, k, t, z_meas, along, sigma_w, sigma_b, sigma_d)
        return True
    dt = t - GF[i, k, GF_T]
    phi = math.exp(-dt / tau_b)
    # Predict: z, d static; b <- phi b (its variance back towards sigma_b^2).
    b = phi * GF[i, k, GF_B]
    pzz, pzd, pdd = GF[i, k, GF_PZZ], GF[i, k, GF_PZD], GF[i, k, GF_PDD]
    pzb = phi * GF[i, k, GF_PZB]
    pdb = phi * GF[i, k, GF_PDB]
    pbb = phi * phi * GF[i, k, GF_PBB] + sigma_b * sigma_b * (1.0 - phi * phi)
    z, d = GF[i, k, GF_Z], GF[i, k, GF_D]
    a = along
    innov = z_meas - (z + a * d + b)  # y - H x
    # P H' and S = H P H' + R
    hz = pzz + a * pzd + pzb
    hd = pzd + a * pdd + pdb
    hb = pzb + a * pdb + pbb
    s_var = hz + a * hd + hb + sigma_w * sigma_w
    GF[i, k, GF_T] = t
    if innov * innov > gate * gate * s_var:
        GF[i, k, GF_B] = b
        GF[i, k, GF_PZB] = pzb
        GF[i, k, GF_PDB] = pdb
        GF[i, k, GF_PBB] = pbb
        GF[i, k, GF_REJECTED] += 1.0
        GF[i, k, GF_SINCE] = math.nan
        if math.isnan(GF[i, k, GF_REJ_SINCE]):
            GF[i, k, GF_REJ_SINCE] = t
        elif t - GF[i, k, GF_REJ_SINCE] > fault_s:
            _gnss_start(GF, i, k, t, z_meas, along, sigma_w, sigma_b, sigma_d)  # it was wrong
        return False
    GF[i, k, GF_REJ_SINCE] = math.nan
    if math.isnan(GF[i, k, GF_SINCE]):
        GF[i, k, GF_SINCE] = t
    # K = P H' / S; x <- x + K e; P <- P - K (H P) = P - (P H')(P H')' / S
    inv = 1.0 / s_var
    GF[i, k, GF_Z] = z + hz * inv * innov
    GF[i, k, GF_D] = d + hd * inv * innov
    GF[i, k, GF_B] = b + hb * inv * innov
    GF[i, k, GF_PZZ] = pzz - hz * hz * inv
    GF[i, k, GF_PZD] = pzd - hz * hd * inv
    GF[i, k, GF_PZB] = pzb - hz * hb * inv
    GF[i, k, GF_PDD] = pdd - hd * hd * inv
    GF[i, k, GF_PDB] = pdb - hd * hb * inv
    GF[i, k, GF_PBB] = pbb - hb * hb * inv
    GF[i, k, GF_ACCEPTED] += 1.0
    if t - GF[i, k, GF_SINCE] >= fault_s:
        GF[i, k, GF_SETTLED] = 1.0
    return True


@jit_inline
def gnss_settled(GF: Any, i: int, k: int) -> bool:
    """Whether the slot's GNSS filter has settled since it last started.

    (Settled: at an epoch, it had agreed with every epoch for ``fault_s``;
    see :func:`gnss_update`.)
    """
    return GF[i, k, GF_SETTLED] > 0.0 and not math.isnan(GF[i, k, GF_Z])


# Coefficients of Acklam's rational approximation of the normal quantile
# (P. J. Acklam, 2003; relative error below 1.2e-9 over (0, 1)).
_A = (-3.969683028665376e01, 2.209460984245205e02, -2.759285104469687e02,
      1.383577518672690e02, -3.066479806614716e01, 2.506628277459239e00)  # fmt: skip
_B = (-5.447609879822406e01, 1.615858368580409e02, -1.556989798598866e02,
      6.680131188771972e01, -1.328068155288572e01)  # fmt: skip
_C = (-7.784894002430293e-03, -3.223964580411365e-01, -2.400758277161838e00,
      -2.549732539343734e00, 4.374664141464968e00, 2.938163982698783e00)  # fmt: skip
_D = (7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e00,
      3.754408661907416e00)  # fmt: skip


@jit_inline
def norm_ppf(q: float) -> float:
    """The standard normal quantile of ``q`` in (0, 1) (Acklam's approximation)."""
    if q <= 0.0:
        return -math.inf
    if q >= 1.0:
        return math.inf
    if q < 0.02425:
        r = math.sqrt(-2.0 * math.log(q))
        num = ((((_C[0] * r + _C[1]) * r + _C[2]) * r + _C[3]) * r + _C[4]) * r + _C[5]
        return num / ((((_D[0] * r + _D[1]) * r + _D[2]) * r + _D[3]) * r + 1.0)
    if q > 1.0 - 0.02425:
        r = math.sqrt(-2.0 * math.log(1.0 - q))
        num = ((((_C[0] * r + _C[1]) * r + _C[2]) * r + _C[3]) * r + _C[4]) * r + _C[5]
        return -num / ((((_D[0] * r + _D[1]) * r + _D[2]) * r + _D[3]) * r + 1.0)
    x = q - 0.5
    r = x * x
    num = (((((_A[0] * r + _A[1]) * r + _A[2]) * r + _A[3]) * r + _A[4]) * r + _A[5]) * x
    return num / (((((_B[0] * r + _B[1]) * r + _B[2]) * r + _B[3]) * r + _B[4]) * r + 1.0)


@jit_leaf
def product_quantile(
    HF: Any, GP: Any, i: int, k: int, h: int, q: float, p_mean: float, p_sd: float
) -> float:
    """The ``q``-quantile of :math:`p` under the grid times a Gaussian N(p_mean, p_sd^2).

    The grid's density is constant within a cell, so within cell :math:`j`
    the product's distribution is :math:`\rho_j \\Phi((p - \bar p)/\\sigma)`
    up to a constant: exact masses per cell from :math:`\\Phi` at the edges,
    and the quantile inverted exactly inside its cell (:func:`norm_ppf`),
    however coarse the grid is against the Gaussian. NaN if they do not
    overlap at all (the product is empty).
    """
    g0 = HF[i, k, h, HF_G0]
    dg = HF[i, k, h, HF_DG]
    inv = 1.0 / (p_sd * math.sqrt(2.0))
    total = 0.0
    prev = 0.5 * math.erfc(-(g0 - p_mean) * inv)
    for j in range(CELLS):
        cur = 0.5 * math.erfc(-(g0 + (j + 1) * dg - p_mean) * inv)
        total += GP[i, k, h, j] * (cur - prev)
        prev = cur
    if total <= 1e-300:
        return math.nan
    target = q * total
    acc = 0.0
    prev = 0.5 * math.erfc(-(g0 - p_mean) * inv)
    for j in range(CELLS):
        cur = 0.5 * math.erfc(-(g0 + (j + 1) * dg - p_mean) * inv)
        m = GP[i, k, h, j] * (cur - prev)
        if acc + m >= target and GP[i, k, h, j] > 0.0:
            phi = prev + (target - acc) / GP[i, k, h, j]
            x = p_mean + p_sd * norm_ppf(min(max(phi, 1e-300), 1.0 - 1e-16))
            return min(max(x, g0 + j * dg), g0 + (j + 1) * dg)
        acc += m
        prev = cur
    return float(g0 + CELLS * dg)


@jit_inline
def mass_between(HF: Any, GP: Any, i: int, k: int, h: int, lo: float, hi: float) -> float:
    """:math:`P(lo \\le p < hi)` under the histogram."""
    return cdf_at(HF, GP, i, k, h, hi) - cdf_at(HF, GP, i, k, h, lo)
