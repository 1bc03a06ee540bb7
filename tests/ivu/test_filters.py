"""Eq. (6) FIR and its trend: hand-worked outputs, the streaming bank against the batch form."""

from __future__ import annotations

import numpy as np
import pytest

from rfbump import paper
from rfbump.errors import ParameterError
from rfbump.ivu.filters import FirBank, moving_average, trend_direction

# A vehicle nearing an RSU, then passing it: RSSI [dBm] per sample.
RSSI = np.array([-60.0, -57.0, -54.0, -60.0, -66.0])
# By hand, order 2 (three taps), the first two outputs over the samples so far:
# -60, (-60 - 57)/2, (-60 - 57 - 54)/3, (-57 - 54 - 60)/3, (-54 - 60 - 66)/3.
FIR = [-60.0, -58.5, -57.0, -57.0, -60.0]


def test_moving_average_matches_the_hand_worked_outputs() -> None:
    assert moving_average(RSSI, order=2).tolist() == pytest.approx(FIR, abs=1e-12)
    x = np.array([1.0, 4.0, 7.0, 10.0, -2.0])
    assert moving_average(x, order=2).tolist() == pytest.approx([1.0, 2.5, 4.0, 7.0, 5.0])


def test_the_default_is_the_papers_three_taps() -> None:
    assert paper.FIR_ORDER == 2
    assert np.array_equal(moving_average(RSSI), moving_average(RSSI, order=2))
    assert FirBank.empty(1).taps == 3


def test_order_zero_is_identity_and_a_long_order_is_the_running_mean() -> None:
    x = np.arange(6.0)
    assert np.array_equal(moving_average(x, order=0), x)
    assert moving_average(x, order=10).tolist() == pytest.approx([0, 0.5, 1, 1.5, 2, 2.5])


def test_rows_are_filtered_independently_along_the_last_axis() -> None:
    two = np.stack([RSSI, RSSI[::-1]])
    out = moving_average(two, order=2)
    assert out[0].tolist() == pytest.approx(FIR)
    assert out[1].tolist() == pytest.approx(moving_average(RSSI[::-1], 2).tolist())
    assert moving_average(np.zeros((2, 0))).shape == (2, 0)


@pytest.mark.parametrize("order", [-1, 65, 2.0, True])
def test_bad_order_is_a_parameter_error(order: object) -> None:
    with pytest.raises(ParameterError, match="fir_order"):
        moving_average([1.0], order=order)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="fir_order"):
        FirBank.empty(1, order=order)  # type: ignore[arg-type]


def test_trend_calls_approach_then_departure_by_hand() -> None:
    # lag 1 on FIR: -, up 1.5, up 1.5, flat, down 3
    assert trend_direction(FIR, 1).tolist() == [0, 1, 1, 0, -1]
    # lag 3: -, -, -, -57 vs -60 (up), -60 vs -58.5 (down)
    assert trend_direction(FIR, 3).tolist() == [0, 0, 0, 1, -1]
    assert trend_direction(FIR, 5).tolist() == [0] * 5
    assert trend_direction(FIR, 1).dtype == np.int8


def test_trend_makes_no_call_on_a_missing_sample() -> None:
    y = np.array([-60.0, np.nan, -50.0, -40.0])
    assert trend_direction(y, 1).tolist() == [0, 0, 0, 1]
    with pytest.raises(ParameterError, match="lag"):
        trend_direction(y, 0)


def test_bank_streams_like_batch_and_respects_mask() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(-60, 5, size=(3, 12))
    bank = FirBank.empty(3, order=2)
    out = np.empty_like(x)
    mask = np.array([True, True, False])
    for k in range(12):
        out[:, k] = bank.push(x[:, k], mask)
    assert np.allclose(out[:2], moving_average(x[:2], 2))
    assert np.all(np.isnan(out[2]))
    bank.reset(np.array([True, False, False]))
    assert np.isnan(bank.output()[0])
    assert np.isfinite(bank.output()[1])


def test_bank_by_hand_a_gap_holds_the_output_and_the_ring_wraps() -> None:
    bank = FirBank.empty(2, order=2)
    on = np.array([True, True])
    only_1 = np.array([False, True])
    assert bank.push(np.array([-60.0, -70.0]), on).tolist() == [-60.0, -70.0]
    assert bank.push(np.array([-57.0, -64.0]), on).tolist() == [-58.5, -67.0]
    # Vehicle 0 hears nothing this tick: its output stays; vehicle 1 fills its ring.
    assert bank.push(np.array([0.0, -58.0]), only_1).tolist() == [-58.5, -64.0]
    # The ring wraps: vehicle 1 now averages -64, -58, -52; vehicle 0 -60, -57, -54.
    out = bank.push(np.array([-54.0, -52.0]), on)
    assert out.tolist() == pytest.approx([-57.0, -58.0])
    assert bank.count.tolist() == [3, 3]
    # After a reset the first sample is the output again.
    bank.reset(np.array([False, True]))
    assert bank.push(np.array([0.0, -80.0]), only_1)[1] == -80.0
