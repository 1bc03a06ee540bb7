"""Limiter backends: one contract, run against ``sim`` and ``can`` (python-can virtual bus)."""

from __future__ import annotations

import contextlib
import itertools
import math
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from rfbump.errors import BackendError, BackendNotFoundError, ParameterError
from rfbump.ivu.limiter import SimLimiter, SpeedLimiter, fuel_cut_decel_mps2, open_limiter

ZONE_MPS = 6 / 3.6
RELEASE_MPS = 120 / 3.6
_channels = itertools.count()

Rig = tuple[SpeedLimiter, Callable[[float], None]]


class LimiterContract:
    """Behaviour every limiter backend must show. ``rig`` yields (limiter, far_side_tick)."""

    @pytest.fixture
    def rig(self) -> Iterator[Rig]:
        raise NotImplementedError

    @staticmethod
    def drive(rig: Rig, t0: float, t1: float, limit: float | None) -> float:
        """Command ``limit`` (None: release) every 0.1 s from t0 to t1; return the time."""
        lim, tick = rig
        t = t0
        while t <= t1 + 1e-9:
            if limit is None:
                lim.release(t)
            else:
                lim.set_limit(limit, t)
            tick(t)
            t = round(t + 0.1, 6)
        return t1

    def test_starts_released(self, rig: Rig) -> None:
        lim, tick = rig
        lim.heartbeat(0.0)
        tick(0.0)
        st = lim.status(0.0)
        assert st.limit_mps == pytest.approx(RELEASE_MPS, abs=0.01)
        assert not st.engaged
        assert st.fault is None

    def test_limit_takes_effect_after_a_lag(self, rig: Rig) -> None:
        lim, tick = rig
        lim.set_limit(ZONE_MPS, 0.0)
        tick(0.0)
        early = lim.status(0.0)
        assert early.limit_mps > ZONE_MPS + 1.0  # not yet in effect
        t = self.drive(rig, 0.1, 3.0, ZONE_MPS)
        st = lim.status(t)
        assert st.engaged
        assert st.limit_mps == pytest.approx(ZONE_MPS, abs=0.02)
        assert st.fault is None

    def test_release_restores_the_limit(self, rig: Rig) -> None:
        lim, _ = rig
        t = self.drive(rig, 0.0, 2.0, ZONE_MPS)
        t = self.drive(rig, t + 0.1, t + 4.0, None)
        st = lim.status(t)
        assert not st.engaged
        assert st.limit_mps == pytest.approx(RELEASE_MPS, abs=0.05)

    def test_a_silent_ivu_never_leaves_the_vehicle_limited(self, rig: Rig) -> None:
        lim, tick = rig
        t = self.drive(rig, 0.0, 2.0, ZONE_MPS)
        for k in range(1, 40):  # nothing from the IVU for 4 s
            tick(t + 0.1 * k)
        st = lim.status(t + 4.0)
        assert not st.engaged
        assert st.limit_mps == pytest.approx(RELEASE_MPS, abs=0.05)

    @pytest.mark.parametrize("bad", [math.nan, -1.0, 200.0])
    def test_rejects_an_impossible_limit(self, rig: Rig, bad: float) -> None:
        lim, _ = rig
        with pytest.raises(ParameterError, match="limit_mps"):
            lim.set_limit(bad, 0.0)

    def test_closed_limiter_refuses_commands(self, rig: Rig) -> None:
        lim, _ = rig
        lim.close()
        with pytest.raises(BackendError):
            lim.set_limit(ZONE_MPS, 0.0)


class TestSimLimiter(LimiterContract):
    @pytest.fixture
    def rig(self) -> Iterator[Rig]:
        lim = open_limiter("sim")
        yield lim, lambda t: None
        lim.close()


class TestCanLimiter(LimiterContract):
    @pytest.fixture
    def rig(self) -> Iterator[Rig]:
        pytest.importorskip("can", reason="the can extra (python-can) is part of make install")
        from rfbump.backends.can_limiter import LimiterEcu

        channel = f"rfbump-test-{next(_channels)}"
        ecu = LimiterEcu(interface="virtual", channel=channel)
        lim = open_limiter("can", interface="virtual", channel=channel)

        def tick(t: float) -> None:
            ecu.poll(t)

        yield lim, tick
        lim.close()
        ecu.close()


# --- CAN specifics -------------------------------------------------------------


def test_crc8_check_value() -> None:
    from rfbump.backends.can_limiter import crc8_sae_j1850

    assert crc8_sae_j1850(b"123456789") == 0x4B


def test_dbc_describes_command_status_and_heartbeat() -> None:
    import cantools

    from rfbump.backends.can_limiter import DBC_PATH

    db = cantools.database.load_file(str(DBC_PATH))
    names = {m.name: {s.name for s in m.signals} for m in db.messages}
    assert {"Counter", "CRC", "SpeedLimit", "LimitActive"} <= names["IVU_SpeedLimitCmd"]
    assert {"Counter", "CRC", "ActualLimit", "Fault"} <= names["LIM_Status"]
    assert {"Counter", "CRC"} <= names["IVU_Heartbeat"]


def _raw_bus(channel: str):  # type: ignore[no-untyped-def]
    import can

    return can.Bus(interface="virtual", channel=channel)


@contextlib.contextmanager
def _ecu_rig() -> Iterator[tuple[Any, SpeedLimiter, Any]]:
    """A limiter ECU, the IVU's CAN limiter and a spy on one virtual bus."""
    from rfbump.backends.can_limiter import LimiterEcu

    channel = f"rfbump-test-{next(_channels)}"
    ecu = LimiterEcu(interface="virtual", channel=channel)
    lim = open_limiter("can", interface="virtual", channel=channel)
    spy = _raw_bus(channel)
    try:
        yield ecu, lim, spy
    finally:
        spy.shutdown()
        lim.close()
        ecu.close()


def test_ecu_rejects_bad_crc_and_replayed_counter() -> None:
    import can

    from rfbump.backends.can_limiter import CMD_ID

    with _ecu_rig() as (ecu, lim, spy):
        lim.set_limit(ZONE_MPS, 0.0)
        frame = spy.recv(timeout=1.0)
        assert frame is not None
        assert frame.arbitration_id == CMD_ID
        ecu.poll(0.0)
        assert ecu.accepted == 1
        # The same frame again: a stale counter.
        spy.send(can.Message(arbitration_id=CMD_ID, data=frame.data, is_extended_id=False))
        ecu.poll(0.1)
        assert ecu.rejected == 1
        assert ecu.fault == "counter"
        # One bit flipped: the CRC catches it.
        bad = bytearray(frame.data)
        bad[0] ^= 0x01
        spy.send(can.Message(arbitration_id=CMD_ID, data=bytes(bad), is_extended_id=False))
        ecu.poll(0.2)
        assert ecu.rejected == 2
        assert ecu.fault == "crc"
        st = lim.status(0.2)
        assert st.fault == "crc"


def test_can_limiter_reports_timeout_without_an_ecu() -> None:
    lim = open_limiter("can", interface="virtual", channel=f"rfbump-test-{next(_channels)}")
    try:
        lim.set_limit(ZONE_MPS, 0.0)
        assert lim.status(1.0).fault == "timeout"
    finally:
        lim.close()


def test_unknown_backend_and_interface_are_clear_errors() -> None:
    with pytest.raises(BackendNotFoundError, match="sim"):
        open_limiter("warp-drive")
    with pytest.raises(BackendError, match="no-such-interface"):
        open_limiter("can", interface="no-such-interface", channel="x")


def test_fuel_cut_alone_cannot_follow_the_paper_profile() -> None:
    # Drag + rolling + engine braking: about 1.2 m/s^2 at 120 km/h, far below mu*g.
    assert 0.8 < fuel_cut_decel_mps2(120 / 3.6) < 1.6
    assert fuel_cut_decel_mps2(10 / 3.6) < fuel_cut_decel_mps2(120 / 3.6)
    sim = SimLimiter(brake_actuator=False)
    assert sim.achievable_decel_mps2(120 / 3.6) < 0.25 * sim.max_decel_mps2
    assert SimLimiter(brake_actuator=True).achievable_decel_mps2(30.0) == pytest.approx(7.0)


def _dbc_counter_comments() -> dict[str, str]:
    import cantools

    from rfbump.backends.can_limiter import DBC_PATH

    db = cantools.database.load_file(str(DBC_PATH))
    return {m.name: str(m.get_signal_by_name("Counter").comment) for m in db.messages}


@pytest.mark.parametrize("modulo", [16, 256])
def test_only_a_step_of_one_is_accepted_as_the_dbc_says(modulo: int) -> None:
    """The DBC: a repeated or skipped counter is a fault. So is a frame two counts old (+14)."""
    from rfbump.backends.can_limiter import _counter_ok

    for last in range(modulo):
        good = [step for step in range(modulo) if _counter_ok(last, (last + step) % modulo, modulo)]
        assert good == [1], (last, good)
    assert _counter_ok(None, 7, modulo)  # the first frame heard
    for comment in _dbc_counter_comments().values():
        assert "+1 mod" in comment
        assert "any other step" in comment


def test_ecu_refuses_a_frame_two_counts_old_and_resumes_after_a_lost_one() -> None:
    import can

    from rfbump.backends.can_limiter import CMD_ID

    with _ecu_rig() as (ecu, lim, spy):
        sent = []
        for k in range(3):
            lim.set_limit(ZONE_MPS, 0.1 * k)
            msg = spy.recv(timeout=1.0)
            assert msg is not None
            sent.append(bytes(msg.data))
            ecu.poll(0.1 * k)
        assert (ecu.accepted, ecu.rejected) == (3, 0)
        # The frame of two commands ago, replayed (a step of +14 mod 16): refused.
        spy.send(can.Message(arbitration_id=CMD_ID, data=sent[0], is_extended_id=False))
        ecu.poll(0.3)
        assert (ecu.accepted, ecu.rejected, ecu.fault) == (3, 1, "counter")
        # The next genuine frame is a step of +3 from the replayed one: refused too ...
        lim.set_limit(ZONE_MPS, 0.4)
        ecu.poll(0.4)
        assert (ecu.accepted, ecu.rejected) == (3, 2)
        # ... and the one after is in step again.
        lim.set_limit(ZONE_MPS, 0.5)
        ecu.poll(0.5)
        assert (ecu.accepted, ecu.rejected, ecu.fault) == (4, 2, None)
        # A lost frame (a skip, +2) costs the frame after it and nothing more.
        lim.set_limit(ZONE_MPS, 0.6)
        assert spy.recv(timeout=1.0) is not None
        while ecu._bus.recv(timeout=0.0) is not None:  # the ECU never sees this one
            pass
        for t in (0.7, 0.8):
            lim.set_limit(ZONE_MPS, t)
            ecu.poll(t)
        assert (ecu.accepted, ecu.rejected) == (5, 3)
