"""The IVU agent in process (real verifier, controller and sim limiter; radio and clock faked)."""

from __future__ import annotations

import math
import pathlib
import time

import pytest

from rfbump import protocol as p
from rfbump.agents.common import JsonLog, StopFlag
from rfbump.agents.ivu_agent import IvuAgent, IvuConfig
from rfbump.agents.provision import provision_site
from rfbump.agents.vehicle_bus import FixedSpeedVehicle, decode_vehicle_state, encode_vehicle_state
from rfbump.backends.radio import RadioBus, RadioMessage
from rfbump.errors import ConfigError
from rfbump.ivu import kernel
from rfbump.ivu.limiter import SimLimiter
from rfbump.units import kmh_to_mps


class FakeRadio(RadioBus):
    name = "fake"

    def __init__(self) -> None:
        super().__init__()
        self.queue: list[RadioMessage] = []

    def _send_raw(self, frame: bytes, rssi_dbm: float) -> None:
        raise AssertionError("the IVU never transmits")

    def _recv_raw(self, timeout_s: float | None) -> RadioMessage | None:
        return self.queue.pop(0) if self.queue else None


class Clock:
    def __init__(self, t: float) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def setup(tmp_path: pathlib.Path):  # type: ignore[no-untyped-def]
    keys = provision_site(tmp_path / "keys", rsu_id=3)
    key = p.load_private_key_pem(keys.rsu_key.read_bytes())
    signer = p.Signer(key, p.load_certificate(keys.rsu_certificate.read_bytes()))
    cfg_path = tmp_path / "ivu.toml"
    cfg_path.write_text(
        f'[ivu]\ntrust_roots = ["{keys.root_public}"]\nstate_dir = "st"\nlog = "ivu.log"\n'
        '[vehicle]\nsource = "fixed"\n[limiter]\nbackend = "sim"\n'
    )
    config = IvuConfig.from_file(cfg_path)
    clock = Clock(time.time())
    radio = FakeRadio()
    agent = IvuAgent(
        config,
        radio=radio,
        vehicle=FixedSpeedVehicle(speed_kmh=100.0),
        limiter=SimLimiter(lag_s=0.0, timeout_s=0.0),
        clock=clock,
        log=JsonLog(str(tmp_path / "ivu.log"), component="ivu"),
        stop=StopFlag(install_signals=False),
    )
    return agent, radio, clock, signer, tmp_path


def _beacon(signer: p.Signer, seq: int, t_s: float, **kw: object) -> bytes:
    b = p.Beacon(
        rsu_id=3,
        seq=seq,
        time_ms=int(t_s * 1000),
        zone_speed_kmh=6.0,
        zone_length_m=20.0,
        zone_offset_m=80.0,
        valid_until_ms=int(t_s * 1000) + 60_000,
        **kw,
    )  # type: ignore[arg-type]
    return signer.sign_beacon(b)


def test_junk_and_forgeries_are_counted_not_raised(setup) -> None:  # type: ignore[no-untyped-def]
    agent, _, clock, signer, _ = setup
    now = clock.t
    junk = [b"", b"\x00" * 5, b"RB\x12" + bytes(100), bytes(range(256)) * 4]
    for data in junk:
        agent.handle(RadioMessage(data or b"x", -50.0, now))
    forged = bytearray(_beacon(signer, 1, now))
    forged[50] ^= 1
    agent.handle(RadioMessage(bytes(forged), -40.0, now))  # CRC now wrong
    agent.handle(RadioMessage(_beacon(signer, 2, now), -40.0, now))  # certificate not yet heard
    rejected = {k: v for k, v in agent.counts.items() if k.startswith("rejected:")}
    assert sum(rejected.values()) == len(junk) + 2
    assert "rejected:UnknownSignerError" in rejected
    assert agent.tick(now) is not None  # and the controller still runs


def test_verified_beacons_reach_the_controller_disabled_ones_do_not(setup) -> None:  # type: ignore[no-untyped-def]
    agent, _, clock, signer, _ = setup
    agent.handle(RadioMessage(signer.certificate_frame(), -60.0, clock.t))
    agent.handle(RadioMessage(_beacon(signer, 1, clock.t, enabled=False), -60.0, clock.t))
    assert agent._pick() is None
    assert agent.counts["disabled_beacons"] == 1
    agent.handle(RadioMessage(_beacon(signer, 2, clock.t), -60.0, clock.t))
    commands = agent.tick(clock.t)
    assert commands is not None
    assert int(commands.rsu_id[0]) == 3  # the controller took the beacon
    assert agent.counts["beacons"] == 2


def test_restart_never_raises_the_limit_faster_than_the_ramp(setup) -> None:  # type: ignore[no-untyped-def]
    agent, _, clock, _, _ = setup
    agent.last_limit_mps = kmh_to_mps(30.0)  # what it commanded before a restart
    sent = []
    for _ in range(20):
        clock.t += 0.1
        agent.tick(clock.t)  # silence: the controller wants the release limit
        sent.append(agent.last_limit_mps)
    steps = [b - a for a, b in zip([kmh_to_mps(30.0), *sent], sent, strict=False)]
    assert max(steps) <= agent.params.release_accel_mps2 * 0.1 + 1e-9
    assert sent[-1] > kmh_to_mps(30.0)  # but it does go up: no stuck limit


def test_saved_state_is_restored_and_a_stale_one_is_not(setup) -> None:  # type: ignore[no-untyped-def]
    agent, _, clock, _, tmp = setup
    agent.tick(clock.t)
    agent.last_limit_mps = kmh_to_mps(40.0)
    agent._save(clock.t)

    def again(dt: float) -> IvuAgent:
        return IvuAgent(
            agent.config,
            radio=FakeRadio(),
            vehicle=FixedSpeedVehicle(),
            limiter=SimLimiter(),
            clock=Clock(clock.t + dt),
            log=JsonLog(str(tmp / "ivu2.log"), component="ivu"),
            stop=StopFlag(install_signals=False),
        )

    fresh = again(1.0)
    assert fresh.restored
    assert math.isclose(fresh.last_limit_mps, kmh_to_mps(40.0))
    stale = again(60.0)
    assert not stale.restored
    assert math.isclose(stale.last_limit_mps, kmh_to_mps(40.0))  # still ramps up from there


@pytest.mark.parametrize("change", ["fewer_alt_rows", "missing_field", "one_slot_fewer"])
def test_a_state_saved_by_another_controller_version_is_discarded(setup, change: str) -> None:  # type: ignore[no-untyped-def]
    # The compiled kernel does not check bounds: a saved state with another
    # layout (session 12 added rows to ``alt``, this one ``served_pass``) must
    # be discarded, not indexed past its end.
    agent, _, clock, _, tmp = setup
    agent.tick(clock.t)
    agent.last_limit_mps = kmh_to_mps(40.0)
    st = agent.state
    if change == "fewer_alt_rows":
        st.alt = st.alt[:7].copy()
    elif change == "missing_field":
        del st.__dict__["served_pass"]
    else:
        st.served_ids = st.served_ids[:1].copy()
    agent._save(clock.t)
    again = IvuAgent(
        agent.config,
        radio=FakeRadio(),
        vehicle=FixedSpeedVehicle(),
        limiter=SimLimiter(),
        clock=Clock(clock.t + 1.0),
        log=JsonLog(str(tmp / "ivu2.log"), component="ivu"),
        stop=StopFlag(install_signals=False),
    )
    assert not again.restored
    assert again.state.alt.shape == (kernel.ALT_ROWS, 1)
    assert math.isclose(again.last_limit_mps, kmh_to_mps(40.0))  # still ramps up from there
    log = (tmp / "ivu2.log").read_text()
    assert "state_discarded" in log
    assert again.tick(clock.t + 1.1) is not None


def test_vehicle_state_message_round_trip() -> None:
    data = encode_vehicle_state(kmh_to_mps(87.65), 12345.6, 271.5)
    speed, odo, heading = decode_vehicle_state(data)
    assert speed == pytest.approx(kmh_to_mps(87.65), abs=1e-4)
    assert odo == pytest.approx(12345.6)
    assert heading == pytest.approx(271.5)
    assert decode_vehicle_state(encode_vehicle_state(1.0, 0.0, None))[2] is None


def test_config_errors_name_the_key(tmp_path: pathlib.Path) -> None:
    bad = tmp_path / "ivu.toml"
    bad.write_text('[ivu]\ntrust_roots = ["r.pem"]\ntick_sec = 0.1\n')
    with pytest.raises(ConfigError, match="tick_sec"):
        IvuConfig.from_file(bad)
    bad.write_text('[ivu]\ntrust_roots = ["r.pem"]\n[controller]\nplan_decel_mps2 = 99.0\n')
    with pytest.raises(ConfigError, match="plan_decel_mps2"):
        IvuConfig.from_file(bad)
    bad.write_text("[ivu]\ntrust_roots = []\n")
    with pytest.raises(ConfigError, match="trust root"):
        IvuConfig.from_file(bad)


def test_a_second_rsu_heard_in_the_same_tick_reaches_the_controller(setup) -> None:  # type: ignore[no-untyped-def]
    # Two RSUs of the same root, both heard every tick: the tracked RSU's
    # beacon is the tick's frame and the other's its second frame, which the
    # controller keeps comparing (a receiver hears every RSU in range).
    agent, _, clock, signer, tmp_path = setup
    root = p.load_private_key_pem((tmp_path / "keys" / "root.key.pem").read_bytes())
    key4 = p.generate_private_key()
    cert4 = p.issue_certificate(
        root,
        rsu_id=4,
        rsu_public_key=key4,
        not_before_s=int(clock.t) - 60,
        not_after_s=int(clock.t) + 3600,
        permissions=p.Permissions(5.0, 80.0),
    )
    signer4 = p.Signer(key4, cert4)
    agent.handle(RadioMessage(signer.certificate_frame(), -60.0, clock.t))
    agent.handle(RadioMessage(signer4.certificate_frame(), -60.0, clock.t))
    for k in range(1, 31):
        clock.t += 0.1
        b4 = p.Beacon(
            rsu_id=4,
            seq=k,
            time_ms=int(clock.t * 1000),
            zone_speed_kmh=6.0,
            zone_length_m=20.0,
            zone_offset_m=80.0,
            valid_until_ms=int(clock.t * 1000) + 60_000,
        )
        agent.handle(RadioMessage(_beacon(signer, k, clock.t), -70.0, clock.t))
        agent.handle(RadioMessage(signer4.sign_beacon(b4), -71.0, clock.t))
        commands = agent.tick(clock.t)
        assert commands is not None
    # RSU 3 keeps the track (its frames all counted); RSU 4's frames, which
    # the tracked RSU's would hide were only one frame a tick handed over,
    # feed the comparison.
    assert int(agent.state.rsu_id[0]) == 3
    assert int(agent.state.alt_rsu_id[0]) == 4
    assert int(agent.state.samples[0]) == 30
