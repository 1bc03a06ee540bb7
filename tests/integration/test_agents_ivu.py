"""The IVU agent: real verifier, controller, marker detector, limiter and GNSS backends.

Most tests run the agent in process (radio and clock faked, so that a
test decides what is heard when). The GNSS ones read a real ``gpsd`` that
``gpsfake`` feeds with NMEA from :mod:`rfbump.backends.nmea_out`; the CAN
ones use python-can's ``virtual`` bus; the config errors run the CLI.
"""

from __future__ import annotations

import dataclasses
import math
import os
import pathlib
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

from rfbump import protocol as p
from rfbump.agents.common import JsonLog, StopFlag
from rfbump.agents.ivu_agent import IvuAgent, IvuConfig
from rfbump.agents.provision import provision_site
from rfbump.backends.gnss import FixedSource
from rfbump.backends.nmea_out import DriveSample, nmea_log
from rfbump.backends.radio import RadioBus, RadioMessage
from rfbump.backends.vehicle_bus import (
    VEHICLE_STATE_ID,
    FixedSpeedVehicle,
    decode_vehicle_state,
    encode_vehicle_state,
)
from rfbump.errors import ConfigError
from rfbump.hil.gnss import gpsd_answers, port_outside_the_ephemeral_range, stop_process_group
from rfbump.ivu import belief as bf
from rfbump.ivu import slots
from rfbump.ivu.geometry import offset
from rfbump.ivu.limiter import SimLimiter
from rfbump.units import kmh_to_mps

pytestmark = pytest.mark.integration

#: Where the tests' road is (Abuja-Kaduna), its bearing, and another site 50 km north.
SITE = (9.35, 7.40)
BEARING = 20.0
ELSEWHERE = offset(SITE[0], SITE[1], 0.0, 50_000.0)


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


class Site:
    """A provisioned test site: keys, a signer for RSU 3, and an agent factory."""

    def __init__(self, tmp: pathlib.Path) -> None:
        self.tmp = tmp
        self.keys = provision_site(tmp / "keys", rsu_id=3)
        key = p.load_private_key_pem(self.keys.rsu_key.read_bytes())
        self.signer = p.Signer(key, p.load_certificate(self.keys.rsu_certificate.read_bytes()))
        self.root = p.load_private_key_pem((tmp / "keys" / "root.key.pem").read_bytes())
        self.clock = Clock(time.time())
        self.seq = 0

    def config(self, extra: str = "", ivu: str = "", name: str = "ivu.toml") -> IvuConfig:
        """A config file ``name`` (its own state directory), ``ivu`` lines added to [ivu]."""
        path = self.tmp / name
        roots = "" if "trust_roots" in ivu else f'trust_roots = ["{self.keys.root_public}"]\n'
        path.write_text(
            f'[ivu]\n{roots}state_dir = "st-{path.stem}"\nlog = "ivu.log"\n{ivu}\n'
            '[vehicle]\nsource = "fixed"\n[limiter]\nbackend = "sim"\n' + extra
        )
        return IvuConfig.from_file(path)

    def agent(self, config: IvuConfig | None = None, **kw: Any) -> IvuAgent:
        kw.setdefault("radio", FakeRadio())
        kw.setdefault("vehicle", FixedSpeedVehicle(speed_kmh=100.0))
        kw.setdefault("limiter", SimLimiter(lag_s=0.0, timeout_s=0.0))
        kw.setdefault("clock", self.clock)
        kw.setdefault("log", JsonLog(str(self.tmp / "ivu.log"), component="ivu"))
        kw.setdefault("stop", StopFlag(install_signals=False))
        return IvuAgent(config or self.config(), **kw)

    def beacon(self, t_s: float | None = None, signer: p.Signer | None = None, **kw: Any) -> bytes:
        self.seq += 1
        s = signer or self.signer
        t = self.clock.t if t_s is None else t_s
        fields: dict[str, Any] = dict(
            rsu_id=s.certificate.rsu_id,
            seq=self.seq,
            time_ms=int(t * 1000),
            zone_speed_kmh=6.0,
            zone_length_m=20.0,
            zone_offset_m=80.0,
            valid_until_ms=int(t * 1000) + 60_000,
        )
        fields.update(kw)
        return s.sign_beacon(p.Beacon(**fields))

    def heard(self, agent: IvuAgent, frame: bytes, rssi_dbm: float = -60.0) -> None:
        agent.handle(RadioMessage(frame, rssi_dbm, self.clock.t))


@pytest.fixture
def site(tmp_path: pathlib.Path) -> Site:
    return Site(tmp_path)


def _slot(agent: IvuAgent, rsu_id: int) -> int:
    ids = agent.state.SI[0, :, slots.SI_ID]
    hit = np.flatnonzero(ids == rsu_id)
    assert hit.size == 1, f"RSU {rsu_id} is not tracked (slots {ids.tolist()})"
    return int(hit[0])


def _events(path: pathlib.Path) -> list[dict[str, Any]]:
    import json

    return [json.loads(line) for line in path.read_text().splitlines() if line.startswith("{")]


# --- receiving: every result type, never raising ----------------------------------------------


def test_junk_and_forgeries_are_counted_not_raised(site: Site) -> None:
    agent = site.agent()
    junk = [b"x", b"\x00" * 5, b"RB\x32" + bytes(100), bytes(range(256)) * 4]
    for data in junk:
        site.heard(agent, data)
    forged = bytearray(site.beacon())
    forged[60] ^= 1
    site.heard(agent, bytes(forged))  # CRC now wrong
    site.heard(agent, site.beacon())  # certificate not yet heard
    rejected = {k: v for k, v in agent.counts.items() if k.startswith("rejected:")}
    assert sum(rejected.values()) == len(junk) + 2
    assert rejected["rejected:UnknownSignerError"] == 1
    assert agent.tick(site.clock.t) is not None  # and the controller still runs
    assert int(agent.state.mode[0]) == 0  # LISTENING: nothing usable was heard


def test_every_result_type_of_the_verifier_is_handled(site: Site) -> None:
    """Certificate, revocation, beacon, geometry frame, marker frame: each to its place."""
    cfg = site.config(ivu="allow_compact = true")
    agent = site.agent(cfg)
    t = site.clock.t
    site.heard(agent, site.signer.certificate_frame())
    rev = p.issue_revocation(
        site.root, (), this_update_ms=int(t * 1000) - 1000, next_update_ms=int(t * 1000) + 60_000
    )
    site.heard(agent, rev.to_bytes())
    site.heard(agent, site.beacon(marker_distance_m=150.0, bearing_deg=BEARING))
    geometry = p.GeometryFrame(4, int(t * 1000) % 65536, zone_lat_deg=SITE[0], zone_lon_deg=SITE[1])
    site.heard(agent, geometry.to_bytes())
    site.heard(agent, p.MarkerFrame(3, 150.0, 1).to_bytes(), rssi_dbm=-70.0)
    site.heard(agent, p.MarkerFrame(3, 99.0, 2).to_bytes())  # a distance never announced
    c = agent.counts
    assert (c["certificates"], c["revocations"], c["beacons"]) == (1, 1, 1)
    assert (c["geometry_frames"], c["marker_frames"]) == (1, 1)
    assert c["rejected:UnannouncedMarkerError"] == 1
    assert not [k for k in c if k.startswith("ignored:")]
    log = _events(site.tmp / "ivu.log")
    assert [e["event"] for e in log].count("revocation") == 1
    assert agent.tick(site.clock.t) is not None
    _slot(agent, 3)  # the beacon reached the controller


def test_a_compact_beacon_takes_its_rsus_geometry_frame(site: Site) -> None:
    cfg = site.config(ivu="secured = false\nallow_compact = true\ntrust_roots = []")
    agent = site.agent(cfg)
    t = site.clock.t
    zone = offset(SITE[0], SITE[1], BEARING, 500.0)
    zone = (round(zone[0], 7), round(zone[1], 7))
    geometry = p.GeometryFrame(9, int(t * 1000) % 65536, zone_lat_deg=zone[0], zone_lon_deg=zone[1])
    b = p.Beacon(9, 1, int(t * 1000), 6.0, 20.0, 80.0, int(t * 1000) + 60_000, bearing_deg=BEARING)
    site.heard(agent, p.encode_compact(b))  # no geometry yet: placed by its offset alone
    agent.tick(site.clock.t)
    k = _slot(agent, 9)
    assert agent.state.SI[0, k, slots.SI_GEO] == 0
    agent.state = agent._fresh()[0]
    site.heard(agent, geometry.to_bytes())
    site.heard(agent, p.encode_compact(dataclasses.replace(b, seq=2)))
    agent.tick(site.clock.t)
    k = _slot(agent, 9)
    assert agent.state.SI[0, k, slots.SI_GEO] == 1  # the zone start is the geometry frame's
    assert agent.state.SF[0, k, slots.SF_LAT0] == pytest.approx(zone[0], abs=1e-9)
    assert agent.state.SF[0, k, slots.SF_LON0] == pytest.approx(zone[1], abs=1e-9)


def test_verified_beacons_reach_the_controller_disabled_ones_do_not(site: Site) -> None:
    agent = site.agent()
    site.heard(agent, site.signer.certificate_frame())
    site.heard(agent, site.beacon(enabled=False))
    site.heard(agent, site.beacon(test_mode=True))
    agent.tick(site.clock.t)
    assert (agent.state.SI[0, :, slots.SI_ID] == -1).all()
    assert (agent.counts["disabled_beacons"], agent.counts["test_mode_beacons"]) == (1, 1)
    site.heard(agent, site.beacon())
    commands = agent.tick(site.clock.t)
    assert commands is not None
    _slot(agent, 3)
    assert agent.counts["beacons"] == 3


def test_a_second_rsu_heard_in_the_same_tick_reaches_the_controller(site: Site) -> None:
    """Every verified frame of the tick goes to the controller, each RSU to its own belief."""
    agent = site.agent()
    key4 = p.generate_private_key()
    now = int(site.clock.t)
    cert4 = p.issue_certificate(
        site.root, rsu_id=4, rsu_public_key=key4, not_before_s=now - 60,
        not_after_s=now + 3600, permissions=p.Permissions(5.0, 80.0),
    )  # fmt: skip
    signer4 = p.Signer(key4, cert4)
    site.heard(agent, site.signer.certificate_frame())
    site.heard(agent, signer4.certificate_frame())
    for _ in range(30):
        site.clock.t += 0.1
        site.heard(agent, site.beacon(), -70.0)
        site.heard(agent, site.beacon(signer=signer4), -71.0)
        assert agent.tick(site.clock.t) is not None
    k3, k4 = _slot(agent, 3), _slot(agent, 4)
    assert k3 != k4
    # both beliefs were updated by their own frames until the last tick
    heard = agent.state.SF[0, [k3, k4], slots.SF_HEARD_T]
    assert heard == pytest.approx([site.clock.t, site.clock.t], abs=0.2)


# --- the marker pass detector ---------------------------------------------------------------


def _past_markers(
    site: Site,
    markers: tuple[tuple[float, float], ...],
    *,
    beacon: bool = True,
    config: IvuConfig | None = None,
) -> IvuAgent:
    """A car at 15 m/s past markers at 100 Hz, each ``(odometer of its peak, distance said)``.

    Each marker's beam is aimed across the road: its RSSI is quadratic in dB
    in the along-road offset. RSU 3's beacons (unless ``beacon`` is false: never
    heard) announce a marker 150 m out.
    """
    agent = site.agent(config, vehicle=FixedSpeedVehicle(speed_kmh=54.0))
    site.heard(agent, site.signer.certificate_frame())
    agent.tick(site.clock.t)  # the first reading: odometer 0 here
    t0 = site.clock.t
    seq = 0
    for tick in range(1, 120):
        site.clock.t = t0 + 0.1 * tick
        if beacon:
            site.heard(agent, site.beacon(marker_distance_m=150.0), -75.0)
        for j in range(10):
            tf = t0 + 0.1 * (tick - 1) + 0.01 * j
            for peak, distance in markers:
                u = 15.0 * (tf - t0) - peak  # along-road offset from the marker [m]
                rssi = -55.0 - 0.08 * u * u
                if rssi > -95.0:
                    seq += 1
                    frame = p.MarkerFrame(3, distance, seq % 65536, 8.0, 25.0).to_bytes()
                    agent.handle(RadioMessage(frame, rssi, tf))
        agent.tick(site.clock.t)
    return agent


def _passes(site: Site) -> list[dict[str, Any]]:
    return [e for e in _events(site.tmp / "ivu.log") if e["event"] == "marker_pass"]


def test_a_marker_pass_becomes_the_controllers_marker_input(site: Site) -> None:
    """Marker frames peaking as the car passes: one pass, placed where the peak was."""
    agent = _past_markers(site, ((60.0, 150.0),))
    assert agent.counts["marker_passes"] == 1
    (ev,) = _passes(site)
    assert (ev["rsu_id"], ev["lead"]) == (3, False)
    assert ev["odometer_m"] == pytest.approx(60.0, abs=1.0)
    k = _slot(agent, 3)
    assert agent.state.SI[0, k, slots.SI_MARKED] == 1  # the belief took the fix
    assert agent.state.SF[0, k, slots.SF_MARK] == pytest.approx(150.0)


def test_a_marker_groups_two_passes_each_reach_the_controller(site: Site) -> None:
    """The group's lead (its frames say 175 m) peaks 25 m before the marker (150 m)."""
    lead = 60.0 - p.MARKER_LEAD_M
    agent = _past_markers(site, ((lead, 150.0 + p.MARKER_LEAD_M), (60.0, 150.0)))
    passes = _passes(site)
    assert [(e["rsu_id"], e["lead"]) for e in passes] == [(3, True), (3, False)]
    assert [e["odometer_m"] for e in passes] == [pytest.approx(lead, abs=1.0),
                                                 pytest.approx(60.0, abs=1.0)]  # fmt: skip
    k = _slot(agent, 3)
    assert agent.state.SI[0, k, slots.SI_MARKED] == 2  # the belief took both fixes
    # In the served order: the served carriageway, beyond doubt.
    assert math.exp(agent.state.HF[0, k, 0, bf.HF_LOGW]) > 0.99


@pytest.mark.parametrize("secured", [False, True])
def test_a_marker_group_heard_without_its_beacon(site: Site, secured: bool) -> None:
    """No beacon of RSU 3 reaches the car, only its marker group's frames (8 km/h, 25 m).

    The compact profile slows for the zone they name (its slot keyed apart from the
    RSU's, its two passes in the served order); the secured profile acts on no unsigned
    frame that no verified beacon announced.
    """
    cfg = site.config(ivu="" if secured else "secured = false\nallow_compact = true")
    lead = 60.0 - p.MARKER_LEAD_M
    agent = _past_markers(site, ((lead, 150.0 + p.MARKER_LEAD_M), (60.0, 150.0)), beacon=False,
                          config=cfg)  # fmt: skip
    assert agent.counts["rejected:UnannouncedMarkerError"] > 0
    passes = _passes(site)
    cmd = agent.last_commands
    assert cmd is not None
    if secured:
        assert passes == []
        assert cmd.limit_mps[0] == agent.params.release_limit_mps
        return
    assert [(e["rsu_id"], e["announced"]) for e in passes] == [(3, False), (3, False)]
    k = _slot(agent, slots.UNANNOUNCED_ID - 3)
    assert agent.state.SI[0, k, slots.SI_MARKED] == 2
    assert math.exp(agent.state.HF[0, k, 0, bf.HF_LOGW]) > 0.99  # the served order
    # 30 m before the zone (150 m past the marker at 60 m) at 15 m/s: braking for it.
    assert (cmd.rsu_id[0], bool(cmd.fallback[0])) == (3, True)
    assert cmd.limit_mps[0] < kmh_to_mps(54.0)


# --- GNSS ------------------------------------------------------------------------------------


def test_a_usable_fix_feeds_the_controller_a_poor_one_counts_as_none(site: Site) -> None:
    zone = offset(SITE[0], SITE[1], BEARING, 300.0)
    zone = (round(zone[0], 7), round(zone[1], 7))
    for sigma, used in ((2.0, True), (40.0, False)):
        gnss = FixedSource(SITE[0], SITE[1], sigma_m=sigma, clock=site.clock)
        agent = site.agent(site.config(name=f"sigma{sigma:g}.toml"), gnss=gnss)
        site.heard(agent, site.signer.certificate_frame())
        for _ in range(5):
            site.clock.t += 0.1
            site.heard(agent, site.beacon(zone_lat_deg=zone[0], zone_lon_deg=zone[1],
                                          bearing_deg=BEARING))  # fmt: skip
            agent.tick(site.clock.t)
        k = _slot(agent, 3)
        assert (agent.counts["gnss_ticks"] == 5) is used
        assert math.isnan(agent.state.GF[0, k, 0]) is not used  # the slot's GNSS filter
        st = agent.status()["gnss"]
        assert st["valid"] is used
        if not used:
            assert "sigma 40.0 m > 10 m" in st["reason"]
            assert agent.position() is None  # nor is it the verifier's position


@pytest.fixture
def gpsfake(tmp_path: pathlib.Path) -> Iterator[Callable[[pathlib.Path], int]]:
    """``gpsfake`` playing a log to a real gpsd on a free loopback port; stopped afterwards."""
    exe = shutil.which("gpsfake")
    if exe is None or shutil.which("gpsd", path=os.environ.get("PATH", "") + ":/usr/sbin") is None:
        pytest.skip("gpsd/gpsfake are not installed (Debian gpsd, gpsd-clients: system-deps.sh)")
    procs: list[subprocess.Popen[bytes]] = []

    def start(log: pathlib.Path) -> int:
        for _ in range(3):  # a port taken meanwhile makes gpsd exit: take another
            port = port_outside_the_ephemeral_range()
            with (tmp_path / "gpsfake.err").open("ab") as err:
                proc = subprocess.Popen(
                    [exe, "-q", "-n", "-c", "0.02", "-P", str(port), str(log)],
                    stdout=subprocess.DEVNULL, stderr=err, start_new_session=True,
                    env={**os.environ, "TMPDIR": str(tmp_path)},
                )  # fmt: skip
            procs.append(proc)
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline and proc.poll() is None:
                if gpsd_answers(port):
                    return port
                time.sleep(0.1)
        raise AssertionError(
            f"gpsfake did not start gpsd: {(tmp_path / 'gpsfake.err').read_text()}"
        )

    yield start
    for proc in procs:
        stop_process_group(proc)


def test_a_relayed_beacon_is_refused_by_the_gnss_position(
    site: Site, gpsfake: Callable[[pathlib.Path], int]
) -> None:
    """A genuine beacon naming a zone 50 km away is refused; one naming this road's is used.

    The position is the agent's own, from a real gpsd that gpsfake feeds
    (a car standing on the road, epochs dated now), read by the ``gpsd``
    backend as the config names it.
    """
    now = time.time()
    drive = [DriveSample(now - 5 + 0.2 * i, SITE[0], SITE[1], math.nan, 0.0, 0.8, True)
             for i in range(200)]  # fmt: skip
    log = site.tmp / "standing.nmea"
    log.write_text(nmea_log(drive), encoding="ascii", newline="")
    port = gpsfake(log)
    cfg = site.config(f'[gnss]\nbackend = "gpsd"\nport = {port}\n')
    site.clock = Clock(time.time())
    agent = site.agent(cfg, clock=time.time)
    deadline = time.monotonic() + 30.0
    while agent.position() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert agent.position() == pytest.approx(SITE, abs=1e-6)
    here = offset(SITE[0], SITE[1], BEARING, 400.0)
    there = offset(ELSEWHERE[0], ELSEWHERE[1], BEARING, 400.0)

    def at(pos: tuple[float, float]) -> dict[str, float]:
        return {"zone_lat_deg": round(pos[0], 7), "zone_lon_deg": round(pos[1], 7)}

    def hear(frame: bytes) -> None:
        agent.handle(RadioMessage(frame, -60.0, time.time()))

    hear(site.signer.certificate_frame())
    hear(site.beacon(t_s=time.time(), bearing_deg=BEARING, **at(there)))
    assert agent.counts["rejected:ZoneTooFarError"] == 1
    assert agent.counts["beacons"] == 0
    agent.tick(time.time())
    assert (agent.state.SI[0, :, slots.SI_ID] == -1).all()  # nothing reached the controller
    hear(site.beacon(t_s=time.time(), bearing_deg=BEARING, **at(here)))
    assert agent.counts["beacons"] == 1
    agent.tick(time.time())
    _slot(agent, 3)
    (line,) = [e for e in _events(site.tmp / "ivu.log") if e["event"] == "frame_rejected"]
    assert line["reason"] == "ZoneTooFarError"
    assert "relayed or replayed" in line["detail"]
    agent.close()


# --- site table, config ----------------------------------------------------------------------


def test_the_site_table_comes_from_the_survey_file(site: Site) -> None:
    from rfbump.sim.scenario import Scenario
    from rfbump.sim.survey import survey_mapping, survey_site
    from rfbump.sim.toml_out import dumps

    scenario = Scenario(rsus=(), vehicles=1)  # a road with one RSU: the paper's
    from dataclasses import replace

    from rfbump.radio.channel import Transmitter
    from rfbump.sim.scenario import RsuSpec

    scenario = replace(scenario, rsus=(RsuSpec(rsu_id=3, carriageway=1, tx=Transmitter(700.0)),))
    sv = survey_site(scenario, drives=1, seed=5)
    (site.tmp / "site.survey.toml").write_text(dumps(survey_mapping(sv)))
    agent = site.agent(site.config(ivu='survey = "site.survey.toml"'))
    assert agent.params.tables.ids.tolist() == [3, -1]
    assert agent.status()["site_table"]["rsus"] == [3]
    plain = site.agent(site.config(name="plain.toml"))
    assert plain.params.tables.ids.tolist() == [-1]  # the generic model only
    with pytest.raises(ConfigError, match=r"ivu\.survey"):
        site.config(ivu='survey = "missing.survey.toml"', name="bad.toml")


def test_config_errors_name_the_key(tmp_path: pathlib.Path) -> None:
    bad = tmp_path / "ivu.toml"
    root = provision_site(tmp_path / "k").root_public
    cases = {
        "tick_sec = 0.1": "tick_sec",
        "tick_s = 5.0": r"ivu\.tick_s",
        "heading_tolerance_deg = 60.0": "heading_tolerance_deg",  # the controller's now
        "[controller]\nplan_decel_mps2 = 99.0": r"controller\.plan_decel_mps2",
        "[controller]\nplan_decel = 3.0": "plan_decel",  # a typo is no silent default
        '[gnss]\nbackend = "glonass"': r"gnss\.backend",
        '[gnss]\nbackend = "gpsd"\nmax_hdop = -1.0': r"gnss\.max_hdop",
        '[gnss]\nbackend = "gpsd"\nbaud = 9600': "gnss",
        "[gnss]\nport = 2947": r"gnss\.backend",
    }
    for text, key in cases.items():
        bad.write_text(f'[ivu]\ntrust_roots = ["{root}"]\n{text}\n')
        with pytest.raises(ConfigError, match=key):
            IvuConfig.from_file(bad)
    bad.write_text("[ivu]\ntrust_roots = []\n")
    with pytest.raises(ConfigError, match="trust root"):
        IvuConfig.from_file(bad)
    # The command says it in one line, naming the file and key, and exits 2.
    bad.write_text(f'[ivu]\ntrust_roots = ["{root}"]\n[gnss]\nbackend = "gpsd"\nmax_hdop = -1.0\n')
    run = subprocess.run(
        [sys.executable, "-m", "rfbump", "ivu", "run", "--config", str(bad)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1, run.stderr
    assert str(bad) in lines[0]
    assert "gnss.max_hdop" in lines[0]


# --- restarts ------------------------------------------------------------------------------


def test_without_a_usable_state_the_limit_rises_no_faster_than_the_ramp(site: Site) -> None:
    agent = site.agent()
    agent.tick(site.clock.t)
    agent.last_limit_mps = kmh_to_mps(30.0)  # what it commanded before a restart
    agent._save(site.clock.t - 60.0)  # saved a minute ago: too old to restore
    again = site.agent(agent.config, clock=Clock(site.clock.t))
    assert not again.restored
    sent = []
    for k in range(1, 60):
        again.clock.t = site.clock.t + 0.1 * k  # type: ignore[attr-defined]
        again.tick(again.clock.t)  # type: ignore[attr-defined]
        sent.append(again.last_limit_mps)
    steps = np.diff([kmh_to_mps(30.0), *sent])
    assert steps.max() <= again.config.restart_ramp_mps2 * 0.1 + 1e-5  # (clock rounding)
    assert sent[-1] > kmh_to_mps(30.0) + 5.0  # but it does go up: no stuck limit


def test_saved_state_is_restored_and_a_stale_one_is_not(site: Site) -> None:
    agent = site.agent()
    site.heard(agent, site.signer.certificate_frame())
    site.heard(agent, site.beacon())
    agent.tick(site.clock.t)
    heard = float(agent.state.SF[0, _slot(agent, 3), slots.SF_HEARD_T])
    agent.last_limit_mps = kmh_to_mps(40.0)
    agent._save(site.clock.t)
    fresh = site.agent(agent.config, clock=Clock(site.clock.t + 2.0))
    assert fresh.restored
    assert math.isclose(fresh.last_limit_mps, kmh_to_mps(40.0))
    # the two seconds down were not listening: the RSU counts as heard just before them
    assert fresh.state.SF[0, _slot(fresh, 3), slots.SF_HEARD_T] == pytest.approx(heard + 2.0)
    stale = site.agent(agent.config, clock=Clock(site.clock.t + 60.0))
    assert not stale.restored
    assert math.isclose(stale.last_limit_mps, kmh_to_mps(40.0))  # still ramps up from there
    other = site.config(extra="[controller]\neps = 1e-3\n", name="other.toml")
    changed = site.agent(other, clock=Clock(site.clock.t + 1.0))
    assert not changed.restored  # saved under other parameters


@pytest.mark.parametrize("change", ["fewer_rows", "missing_field", "two_vehicles"])
def test_a_state_saved_by_another_controller_version_is_discarded(site: Site, change: str) -> None:
    # The compiled kernel does not check bounds: a state with another layout must
    # be discarded, not indexed past its end.
    agent = site.agent()
    agent.tick(site.clock.t)
    agent.last_limit_mps = kmh_to_mps(40.0)
    st = agent.state
    if change == "fewer_rows":
        st.SF = st.SF[:, :, :-1].copy()
    elif change == "missing_field":
        del st.__dict__["GF"]
    else:
        st.VF = np.repeat(st.VF, 2, axis=0)
    agent._save(site.clock.t)
    again = site.agent(agent.config, clock=Clock(site.clock.t + 1.0),
                       log=JsonLog(str(site.tmp / "ivu2.log"), component="ivu"))  # fmt: skip
    assert not again.restored
    assert again.state.SF.shape == (1, slots.SLOTS, slots.SF_ROWS)
    assert math.isclose(again.last_limit_mps, kmh_to_mps(40.0))  # still ramps up from there
    assert "state_discarded" in (site.tmp / "ivu2.log").read_text()
    assert again.tick(site.clock.t + 1.1) is not None


# --- the vehicle bus and the limiter on CAN ----------------------------------------------------


def test_vehicle_state_message_round_trip() -> None:
    data = encode_vehicle_state(kmh_to_mps(87.65), 12345.6, 271.5)
    speed, odo, heading = decode_vehicle_state(data)
    assert speed == pytest.approx(kmh_to_mps(87.65), abs=1e-4)
    assert odo == pytest.approx(12345.6)
    assert heading == pytest.approx(271.5)
    assert decode_vehicle_state(encode_vehicle_state(1.0, 0.0, None))[2] is None


def test_speed_and_odometer_from_can_and_the_limit_back_on_it(site: Site) -> None:
    """python-can's virtual bus: RFB_VEHICLE_STATE in, IVU_SpeedLimitCmd out to the ECU."""
    can = pytest.importorskip("can")
    pytest.importorskip("cantools")
    from rfbump.backends.can_limiter import LimiterEcu

    channel = f"rfbump-test-{os.getpid()}"
    bus_opts = f'interface = "virtual"\nchannel = "{channel}"\n'
    cfg_path = site.tmp / "can.toml"
    cfg_path.write_text(
        f'[ivu]\ntrust_roots = ["{site.keys.root_public}"]\nstate_dir = "st"\nlog = "ivu.log"\n'
        f'[vehicle]\nsource = "can"\n{bus_opts}[limiter]\nbackend = "can"\n{bus_opts}'
    )
    cfg = IvuConfig.from_file(cfg_path)
    car = can.Bus(interface="virtual", channel=channel)
    ecu = LimiterEcu(interface="virtual", channel=channel, model=SimLimiter(lag_s=0.0))
    agent = IvuAgent(cfg, radio=FakeRadio(), stop=StopFlag(install_signals=False),
                     log=JsonLog(str(site.tmp / "ivu.log"), component="ivu"))  # fmt: skip
    try:
        odo = 1000.0
        for k in range(40):
            now = time.time()
            odo += 2.5
            msg = can.Message(arbitration_id=VEHICLE_STATE_ID, is_extended_id=False,
                              data=encode_vehicle_state(25.0, odo, None))  # fmt: skip
            car.send(msg)
            deadline = time.monotonic() + 2.0
            while agent.vehicle.read(now) is None and time.monotonic() < deadline:
                time.sleep(0.005)
            if k == 0:
                site.heard(agent, site.signer.certificate_frame())
            site.clock.t = now
            site.heard(agent, site.beacon(), -50.0)
            commands = agent.tick(now)
            assert commands is not None
            status = ecu.poll(time.time())
        reading = agent.vehicle.read(time.time())
        assert reading is not None
        assert reading.speed_mps == pytest.approx(25.0, abs=0.01)
        assert reading.odometer_m == pytest.approx(odo, abs=0.1)
        assert ecu.accepted >= 30
        assert ecu.rejected == 0
        # the ECU holds what the controller commanded (0.01 km/h on the wire)
        assert status.commanded_mps == pytest.approx(agent.last_limit_mps, abs=0.01)
        assert agent.last_limit_mps < kmh_to_mps(100.0)  # -50 dBm: it is braking
    finally:
        agent.close()
        car.shutdown()
        ecu.close()


def test_gnss_clock_placement_uses_the_receivers_time_when_it_agrees(site: Site) -> None:
    """A fix is placed at its epoch when the receiver's clock agrees with ours, else at arrival."""
    from rfbump.backends.gnss import GnssFix, ReplaySource

    t = site.clock.t
    good = GnssFix(t - 0.3, SITE[0], SITE[1], 2.0, math.nan, 0.0, True, 1.0, 3, "r",
                   received_s=t - 0.2)  # fmt: skip
    off = GnssFix(t - 3600.0, SITE[0], SITE[1], 2.0, math.nan, 0.0, True, 1.0, 3, "r",
                  received_s=t - 0.2)  # fmt: skip
    for fix, placed in ((good, t - 0.3), (off, t - 0.2)):
        agent = site.agent(site.config(name=f"placed{placed - t:.1f}.toml"),
                           gnss=ReplaySource([fix], clock=site.clock))  # fmt: skip
        got = agent._gnss_inputs(t)
        assert got["gnss_valid"]
        assert got["gnss_time_s"] == pytest.approx(placed)


def test_the_log_says_when_gnss_comes_and_goes(site: Site) -> None:
    from rfbump.backends.gnss import GnssFix, ReplaySource

    t = site.clock.t
    src = ReplaySource(clock=site.clock, max_age_s=0.95)
    agent = site.agent(gnss=src)
    src.push(GnssFix(t, SITE[0], SITE[1], 2.0, math.nan, 0.0, True, 1.0, 3, "r", received_s=t))
    for _ in range(30):
        site.clock.t += 0.1
        agent.tick(site.clock.t)
    events = [e for e in _events(site.tmp / "ivu.log") if e["event"].startswith("gnss")]
    assert [e["event"] for e in events] == ["gnss_fix", "gnss_lost"]
    assert "stale" in events[1]["reason"]
    assert agent.counts["gnss_ticks"] == 9  # valid while younger than max_age_s (0.95 s)
