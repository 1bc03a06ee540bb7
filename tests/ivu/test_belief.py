"""The belief's updates (rfbump.ivu.belief) against likelihoods computed by hand.

A belief of :data:`~rfbump.ivu.belief.CELLS` cells 10 m wide over the pole's
odometer reading [0, 320) m, on a site whose served profile is a straight
line of 0.5 dB/m, so that every number below can be worked on paper.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rfbump.ivu import belief as bf
from rfbump.ivu import sitetable

C = bf.CELLS
SHADOW, FADE, OFFSET_SD, DECORR = 3.0, 0.0, 4.0, 20.0


def _grid(lo: float = 0.0, hi: float = 320.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    HF = np.zeros((1, 1, 2, bf.HF_ROWS))
    GP = np.zeros((1, 1, 2, C))
    GM = np.zeros((1, 1, 2, 2 * C))
    bf.init_grid(HF, GP, GM, 0, 0, 0, lo, hi, 0.0, OFFSET_SD)
    return HF, GP, GM


def _line_table() -> np.ndarray:
    """A table row whose served mean is -60 + 0.5 (u - 480) dBm, with no deviation of its own."""
    u = sitetable.u_grid()
    tab = np.zeros((1, 2, 2, u.size))
    tab[0, :, sitetable.T_MEAN] = -60.0 + 0.5 * (u - 480.0)
    tab[0, :, sitetable.T_SD] = 0.0
    return tab


def _rssi(HF, GP, GM, s: float, y: float, beta: float) -> float:
    tmp = np.zeros(bf.SCRATCH_CELLS)
    return bf.rssi_update(
        HF, GP, GM, 0, 0, 0, s, y, _line_table(), 0, SHADOW, FADE, DECORR, beta, tmp
    )


def test_a_uniform_grid_has_equal_cells_and_the_offset_prior() -> None:
    HF, GP, _ = _grid()
    assert HF[0, 0, 0, bf.HF_DG] == 10.0
    assert HF[0, 0, 0, bf.HF_PBB] == OFFSET_SD**2
    np.testing.assert_array_equal(GP[0, 0, 0], np.full(C, 1.0 / C))
    assert bf.quantile(HF, GP, 0, 0, 0, 0.25) == pytest.approx(80.0)


@pytest.mark.parametrize("beta", [1.0, 0.7])
def test_the_first_frame_weighs_three_cells_by_their_student_t(beta: float) -> None:
    HF, GP, GM = _grid()
    GP[0, 0, 0] = 0.0
    GP[0, 0, 0, :3] = 1.0 / 3.0  # the pole at 5, 15 or 25 m
    # At odometer 500 the cells are u = 495, 485, 475 m past the pole: the profile
    # says -52.5, -57.5, -62.5 dBm. The frame reads -57.5: residuals e = -5, 0, +5.
    ev = _rssi(HF, GP, GM, 500.0, -57.5, beta)
    # First frame: no correlation yet (rho = 0), so P_aa = 3^2, P_ab = 0, P_bb = 4^2:
    # S = 9 + 16 = 25 for every cell; t = e^2 / (nu S) = 25 / 75 = 1/3 or 0.
    # L = ((1 + t)^2 sqrt(S))^-beta: (16/9 * 5)^-beta at the sides, 5^-beta in the middle.
    side, mid = (80.0 / 9.0) ** -beta, 5.0**-beta
    total = (2 * side + mid) / 3.0
    assert ev == pytest.approx(math.log(total), rel=1e-12)
    got = GP[0, 0, 0, :3] / GP[0, 0, 0].sum()
    np.testing.assert_allclose(got, np.array([side, mid, side]) / (2 * side + mid), rtol=1e-12)
    assert (GP[0, 0, 0, 3:] == 0.0).all()  # no mass is made where there was none
    if beta == 1.0:
        np.testing.assert_allclose(got, [9 / 34, 16 / 34, 9 / 34], rtol=1e-12)
    # Kalman gain K = P H' / S = (9/25, 16/25); the Student-t's weight 1/(1+t) = 3/4
    # at the sides: the means move by K e w = (1.35, 2.4) dB there.
    np.testing.assert_allclose(GM[0, 0, 0, :3], [-1.35, 0.0, 1.35], atol=1e-12)
    np.testing.assert_allclose(GM[0, 0, 0, C : C + 3], [-2.4, 0.0, 2.4], atol=1e-12)
    # P = (I - K H) P-: P_aa = 9 - 9/25*9, P_ab = -9/25*16, P_bb = 16 - 16/25*16.
    assert HF[0, 0, 0, bf.HF_P] == pytest.approx(5.76)
    assert HF[0, 0, 0, bf.HF_PAB] == pytest.approx(-5.76)
    assert HF[0, 0, 0, bf.HF_PBB] == pytest.approx(5.76)
    assert HF[0, 0, 0, bf.HF_LAST_ODO] == 500.0


def test_a_second_frame_half_a_correlation_later_counts_the_shadowing_once() -> None:
    HF, GP, GM = _grid()
    GP[0, 0, 0] = 0.0
    GP[0, 0, 0, :3] = 1.0 / 3.0
    _rssi(HF, GP, GM, 500.0, -57.5, 1.0)
    before = GP[0, 0, 0, :3].copy()
    # 20 ln 2 m on: rho = 1/2. P_aa- = 5.76/4 + 9 * 3/4 = 8.19, P_ab- = -2.88,
    # P_bb- = 5.76: S = 8.19 - 5.76 + 5.76 = 8.19.
    s2 = 500.0 + DECORR * math.log(2.0)
    u_mid = s2 - 15.0
    y = -60.0 + 0.5 * (u_mid - 480.0)  # exactly the middle cell's profile
    _rssi(HF, GP, GM, s2, y, 1.0)
    # The middle cell's means are 0, so its residual is 0: L = 8.19^-1/2.
    # A side cell: e = (y - mu) - rho m - n, with mu 5 dB off and (m, n) = (-/+1.35, -/+2.4).
    lik = []
    for j, (m, nb) in enumerate([(-1.35, -2.4), (0.0, 0.0), (1.35, 2.4)]):
        mu = -60.0 + 0.5 * (s2 - (5.0 + 10.0 * j) - 480.0)
        e = (y - mu) - 0.5 * m - nb
        t = e * e / (3.0 * 8.19)
        lik.append(1.0 / ((1.0 + t) ** 2 * math.sqrt(8.19)))
    want = before * np.array(lik)
    np.testing.assert_allclose(GP[0, 0, 0, :3], want, rtol=1e-12)
    # The side cells' residuals shrink to -5 + 0.675 + 2.4 = -1.925 and its mirror: the
    # offset they learnt from the first frame explains most of their 5 dB.
    assert lik[0] == pytest.approx(lik[2])
    assert lik[0] == pytest.approx(1.0 / ((1 + 1.925**2 / 24.57) ** 2 * math.sqrt(8.19)))
    assert lik[1] > lik[0]


def test_a_marker_fix_moves_the_belief_onto_its_window_and_weighs_it() -> None:
    HF, GP, GM = _grid()  # uniform over [0, 320): 1/320 per metre
    tmp = np.zeros(3 * C)
    span = 1000.0
    # The window: 100-164 m (2 m cells). It held 64/320 = 0.2 of the mass; within it
    # the belief stays uniform (1/32 a cell), mixed with 1e-3 of a uniform over the span.
    bf.fix_window(HF, GP, GM, 0, 0, 0, 100.0, 164.0, span, tmp)
    assert HF[0, 0, 0, bf.HF_G0] == 100.0
    assert HF[0, 0, 0, bf.HF_DG] == 2.0
    cell = (1 - bf.RSSI_FAILURE) * 0.2 / 32 + bf.RSSI_FAILURE * 2.0 / span
    np.testing.assert_allclose(GP[0, 0, 0], np.full(C, cell), rtol=1e-12)
    # The fix: level with the marker at odometer 140, the marker 8 m past the pole,
    # deviation 1 m: the pole at 132. Cell centres 101, 103, ... 163: e = 31 - centre + 100.
    sigma = 1.0
    ev = bf.fix_update(HF, GP, 0, 0, 0, 140.0, 8.0, sigma)
    root = math.sqrt(2 * math.pi)
    core = (1 - 0.03 - 1e-5) / root  # FIX_TAIL 3 % at 4 sigma, FIX_GROSS 1e-5 over 1 km
    tail = 0.03 / (4.0 * root)
    centres = 101.0 + 2.0 * np.arange(C)
    e = 140.0 - (centres + 8.0)
    lik = core * np.exp(-(e**2) / 2) + tail * np.exp(-(e**2) / 32) + 1e-5 / 1000.0
    np.testing.assert_allclose(GP[0, 0, 0], cell * lik, rtol=1e-12)
    assert ev == pytest.approx(math.log(float(np.sum(cell * lik))), rel=1e-12)
    bf.normalize(GP, 0, 0, 0)
    # Symmetric about 132 (the cells at 131 and 133): the median is the pole.
    assert bf.quantile(HF, GP, 0, 0, 0, 0.5) == pytest.approx(132.0, abs=1e-9)
    # 95 % within two metres or so of it (the core's 1.96 sigma plus the tail's share).
    lo, hi = bf.quantile(HF, GP, 0, 0, 0, 0.025), bf.quantile(HF, GP, 0, 0, 0, 0.975)
    assert 129.0 < lo < 131.0
    assert 133.0 < hi < 135.0


def test_a_fix_far_from_a_confident_belief_is_still_believed() -> None:
    HF, GP, GM = _grid(0.0, 64.0)  # RSSI says the pole is within 0-64 m (2 m cells)
    tmp = np.zeros(3 * C)
    # The marker says 500 m: outside the belief's support altogether. Only the
    # mixture with the RSSI's failure keeps any mass in the window.
    bf.fix_window(HF, GP, GM, 0, 0, 0, 480.0, 520.0, 2000.0, tmp)
    assert bf.mass_between(HF, GP, 0, 0, 0, 0.0, 64.0) == 0.0
    np.testing.assert_allclose(GP[0, 0, 0], bf.RSSI_FAILURE * 1.25 / 2000.0, rtol=1e-12)
    bf.fix_update(HF, GP, 0, 0, 0, 500.0, 0.0, 1.0)
    bf.normalize(GP, 0, 0, 0)
    assert bf.quantile(HF, GP, 0, 0, 0, 0.5) == pytest.approx(500.0, abs=0.7)


def test_a_fix_doubts_the_carriageway_by_the_rssi_failure_rate() -> None:
    # RSSI says the other carriageway, 1 - 1e-12; the weights it gives are as wrong
    # as its position belief when it fails: w0 <- (1 - f) w0 + f / 2.
    HF = np.zeros((1, 1, 2, bf.HF_ROWS))
    HF[0, 0, :, bf.HF_ALIVE] = 1.0
    HF[0, 0, 0, bf.HF_LOGW] = math.log(1e-12)
    HF[0, 0, 1, bf.HF_LOGW] = math.log1p(-1e-12)
    bf.doubt(HF, 0, 0)
    f = bf.RSSI_FAILURE
    w0 = (1 - f) * 1e-12 + f / 2
    assert math.exp(HF[0, 0, 0, bf.HF_LOGW]) == pytest.approx(w0, rel=1e-12)
    assert math.exp(HF[0, 0, 1, bf.HF_LOGW]) == pytest.approx(1 - w0, rel=1e-12)
    # A hypothesis already dropped stays dropped: the other's weight is left alone.
    HF[0, 0, 1, bf.HF_ALIVE] = 0.0
    HF[0, 0, 0, bf.HF_LOGW] = 0.0
    bf.doubt(HF, 0, 0)
    assert HF[0, 0, 0, bf.HF_LOGW] == 0.0


def test_silence_takes_down_the_cells_that_say_the_rsu_would_be_heard() -> None:
    HF, GP, GM = _grid()
    # At odometer 500 cell j (pole at 5 + 10 j) hears -52.5 - 5 j dBm by the line profile.
    # With the receiver's threshold at -70 dBm a silence is unlikely (1 - Phi(z)) for the
    # strong cells and likely for the weak ones; sigma^2 = 3^2 + 0 + 4^2 = 25.
    ev = bf.silence_update(HF, GP, GM, 0, 0, 0, 500.0, _line_table(), 0, SHADOW, FADE, -70.0)
    mu = -52.5 - 5.0 * np.arange(C)
    miss = np.maximum(
        0.5 * np.array([math.erfc((m + 70.0) / math.sqrt(2 * 25.0)) for m in mu]),
        bf.SILENCE_FLOOR,
    )
    np.testing.assert_allclose(GP[0, 0, 0], miss / C, rtol=1e-12)
    assert ev == pytest.approx(math.log(miss.mean()), rel=1e-12)
    # The strongest cell, 3.5 deviations above the threshold: 1 - Phi(3.5) = 2.3e-4.
    assert GP[0, 0, 0, 0] * C == pytest.approx(2.326e-4, rel=1e-3)
    assert GP[0, 0, 0, -1] * C == pytest.approx(1.0)  # -207.5 dBm: silence is certain


@pytest.mark.parametrize("beta", [0.3, 0.7, 1.0])
def test_pow_neg_is_libms_power_within_a_few_ulp(beta: float) -> None:
    rng = np.random.default_rng(11)
    x = np.concatenate(
        [np.geomspace(1e-300, 1e300, 4001), rng.uniform(0.5, 1e4, 2000), [1.0, 2.0, 0.5]]
    )
    got = np.array([bf.pow_neg(float(v), beta) for v in x])
    want = x**-beta
    # The update's range, (1 + t)^2 sqrt(S) from about 1 to 1e6: a few ulp.
    near = (x >= 0.5) & (x <= 1e6)
    np.testing.assert_allclose(got[near], want[near], rtol=5e-15, atol=0)
    # Far out, y = -beta ln x is hundreds and its last bits are the result's: 1e-13.
    finite = np.isfinite(want) & (want > 1e-300) & (want < 1e300)
    np.testing.assert_allclose(got[finite], want[finite], rtol=2e-13, atol=0)


def test_pow_neg_plain_python_gives_the_compiled_bits() -> None:
    py = getattr(bf.pow_neg, "py_func", bf.pow_neg)
    for v in np.geomspace(1e-310, 1e300, 301):
        assert py(float(v), 0.7) == bf.pow_neg(float(v), 0.7), v


def test_pow_neg_edges_return_what_the_power_is() -> None:
    f = bf.pow_neg
    assert f(0.0, 0.7) == math.inf
    assert f(math.inf, 0.7) == 0.0
    assert math.isnan(f(math.nan, 0.7))
    assert math.isnan(f(-1.0, 0.7))
    assert f(5e-324, 0.7) == pytest.approx(5e-324**-0.7, rel=1e-13)  # subnormal
    assert f(1e-300, 3.0) == math.inf  # e^{2072}: past the doubles
    assert f(1e300, 3.0) == 0.0  # e^{-2072}: below them


def test_float_bits_round_trip_compiled_and_plain() -> None:
    import struct

    from rfbump.jit import HAVE_NUMBA, bits_float, float_bits

    values = (0.0, -0.0, 1.0, -2.5, 5e-324, 1.7976931348623157e308, math.inf, -math.inf)
    want = [struct.unpack("<q", struct.pack("<d", v))[0] for v in values]
    assert [float_bits(v) for v in values] == want
    assert [bits_float(b) for b in want] == list(values)
    if HAVE_NUMBA:
        import numba

        @numba.njit
        def both(x: np.ndarray, out: np.ndarray, back: np.ndarray) -> None:
            for j in range(x.size):
                out[j] = float_bits(x[j])
                back[j] = bits_float(out[j])

        x = np.array(values)
        out, back = np.zeros(x.size, dtype=np.int64), np.zeros(x.size)
        both(x, out, back)
        assert out.tolist() == want
        assert back.tolist() == list(values)
