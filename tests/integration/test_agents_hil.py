"""The HIL rig with real RSU and IVU agent processes: the paper's approach, markers, GNSS, faults.

Every run is a real-time ``rfbump hil`` process with its own two agents, UDP
ports and CAN multicast port, on the 1000 m paper road of
``data/hil_compare.toml`` from the road's start (as the simulator starts its
car), with the simulator's IVU parameters for the scenario. They run in two
waves (~2 min): the two compared with the simulator alone, then the six
others together.
"""

from __future__ import annotations

import json
import pathlib
import shutil
import subprocess
import sys
from typing import Any

import pytest

from rfbump import paper
from rfbump import protocol as p
from rfbump.hil.compare import EQUAL, TOLERANCES

pytestmark = [pytest.mark.integration, pytest.mark.slow]

pytest.importorskip(
    "can", reason="the can extra (python-can, msgpack) is needed for the rig's CAN bus"
)
pytest.importorskip("msgpack", reason="python-can's udp_multicast needs msgpack")

DATA = pathlib.Path(__file__).parent / "data"
COMPARE = DATA / "hil_compare.toml"
MARKER = DATA / "hil_marker.toml"
HAVE_GPSD = shutil.which("gpsd") is not None or pathlib.Path("/usr/sbin/gpsd").exists()

# (scenario, extra arguments), in waves. Each run is a real-time drive that keeps a
# core about a sixth busy, but the figures the rig shares with the simulator move
# with the machine's load (see rfbump.hil.compare: with four runs at once, the
# marker run's peak deceleration came 1.1 m/s^2 below the simulator's): the two
# runs compared with the simulator go alone, the six that check behaviour together.
WAVES: list[dict[str, tuple[pathlib.Path, list[str]]]] = [
    {"rssi": (COMPARE, []), "marker": (MARKER, [])},
    {
        "gnss": (COMPARE, ["--positioning", "gnss"]),
        "bursts": (COMPARE, ["--drop-burst", "2:1.5", "--drop-burst", "14:1.0"]),
        "flood": (COMPARE, ["--flood-factor", "10"]),
        "replay": (COMPARE, ["--replay-at", "12"]),
        "rsu_restart": (COMPARE, ["--restart-rsu-at", "4", "--restart-gap", "1.5"]),
        "ivu_restart": (COMPARE, ["--restart-ivu-below", "100", "--restart-gap", "0.2"]),
    },
]


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, Any]]:
    base = tmp_path_factory.mktemp("hil")
    out: dict[str, dict[str, Any]] = {}
    for wave in WAVES:
        procs = {}
        for name, (scenario, extra) in wave.items():
            if name == "gnss" and not HAVE_GPSD:
                continue
            cmd = [
                sys.executable, "-m", "rfbump", "hil", "--scenario-file", str(scenario),
                "--json", "--keep", str(base / name), "--max-time", "150", *extra,
            ]  # fmt: skip
            procs[name] = subprocess.Popen(
                cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
            )
        for name, proc in procs.items():
            stdout, stderr = proc.communicate(timeout=300)
            assert proc.returncode == 0, f"{name}: exit {proc.returncode}\n{stderr[-3000:]}"
            out[name] = json.loads(stdout)
    return out


def _simulate(scenario: pathlib.Path, *extra: str) -> dict[str, Any]:
    sim = subprocess.run(
        [sys.executable, "-m", "rfbump", "simulate", "--scenario-file", str(scenario), "--json",
         *extra],
        capture_output=True, text=True, timeout=600, check=True,
    )  # fmt: skip
    result: dict[str, Any] = json.loads(sim.stdout)
    return result


def _transitions(r: dict[str, Any]) -> list[tuple[str, str]]:
    return [tuple(t) for t in r["hil"]["ivu_transitions"]]  # type: ignore[misc]


def _brought_to_zone_speed_and_released(r: dict[str, Any]) -> None:
    assert r["zone_crossings"] == 1
    assert r["speed_at_zone_kmh"]["max"] <= paper.BUMP_SPEED_MAX_KMH
    assert r["max_speed_in_zone_kmh"]["max"] <= paper.BUMP_SPEED_MAX_KMH
    assert r["never_released"] == 0
    assert r["false_brakings"] == 0
    assert r["decel_within_limit"]
    transitions = _transitions(r)
    assert any(to == "ZONE" for _, to in transitions)
    # Released after the zone, then (the served RSU behind) listening for the next one.
    assert any(to == "RELEASED" for fr, to in transitions if fr == "ZONE")
    assert transitions[-1][1] in ("RELEASED", "LISTENING")
    assert r["still_on_road"] == 0  # it drove to the road's end
    assert r["hil"]["exit_codes"] == {"rsu": 0, "ivu": 0}  # both agents stopped cleanly


def _agrees(h: dict[str, Any], s: dict[str, Any]) -> None:
    """Every compared figure within the tolerance rfbump.hil.compare states."""
    missing = set(s) - set(h)
    assert not missing, f"HIL output lacks the simulator's keys {sorted(missing)}"
    for key in EQUAL:
        assert h[key] == s[key], key
    for key, stat, label, tol in TOLERANCES:
        hv = h[key] if stat is None else h[key][stat]
        sv = s[key] if stat is None else s[key][stat]
        assert hv is not None, label
        assert sv is not None, label
        assert abs(hv - sv) <= tol, f"{label}: HIL {hv:.2f}, simulator {sv:.2f}, tolerance {tol}"


def test_paper_approach_with_real_agents(runs: dict[str, dict[str, Any]]) -> None:
    """120 km/h to at most 12 km/h at the zone, then released, both agents real."""
    r = runs["rssi"]
    _brought_to_zone_speed_and_released(r)
    assert r["hil"]["positioning"] == "rssi"
    assert r["hil"]["rig"]["forwarded"] > 100
    assert r["hil"]["ivu_frames"]["beacons"] > 100


def test_hil_agrees_with_the_simulator_rssi(runs: dict[str, dict[str, Any]]) -> None:
    """The same scenario and seed through `rfbump simulate` and the rig: the same outcome."""
    s = _simulate(COMPARE)
    assert s["vehicles"] == runs["rssi"]["vehicles"] == 1
    _agrees(runs["rssi"], s)


def test_marker_mode_with_real_agents(runs: dict[str, dict[str, Any]]) -> None:
    """The RSU agent's marker frames through the marker's link; the IVU agent's detector fixes."""
    r = runs["marker"]
    _brought_to_zone_speed_and_released(r)
    h = r["hil"]
    assert h["positioning"] == "marker"
    assert h["rig"]["marker_frames_from_rsu"] > 500  # 100 Hz while the zone is in force
    assert h["rig"]["marker_forwarded"] > 20  # heard only near the marker
    assert h["ivu_frames"]["marker_frames"] > 20
    # One confirmed pass of each of RSU 1's group: its lead first (the served direction).
    lead, fix = h["ivu_marker_passes"]
    assert (lead["rsu_id"], lead["lead"], fix["rsu_id"], fix["lead"]) == (1, True, 1, False)
    # The pass fixes on the odometer against where the markers stand (the odometer
    # reads long by the simulator's vehicle 0's scale error, 0.89 % here).
    marker_x = 450.0 + 80.0 - 150.0
    assert abs(fix["odometer_m"] / h["odometer_scale"] - marker_x) < 4.0
    assert abs(lead["odometer_m"] / h["odometer_scale"] - (marker_x - p.MARKER_LEAD_M)) < 4.0


def test_hil_agrees_with_the_simulator_marker(runs: dict[str, dict[str, Any]]) -> None:
    s = _simulate(MARKER)
    _agrees(runs["marker"], s)


@pytest.mark.skipif(not HAVE_GPSD, reason="gpsd is not installed (Debian package gpsd)")
def test_gnss_through_a_real_gpsd(runs: dict[str, dict[str, Any]]) -> None:
    """NMEA of the emulated vehicle -> a real gpsd -> the IVU agent's gpsd backend."""
    r = runs["gnss"]
    _brought_to_zone_speed_and_released(r)
    h = r["hil"]
    assert h["positioning"] == "gnss"
    assert h["gnss"]
    assert h["rig"]["nmea_epochs"] > 100  # 5 Hz over the run
    assert h["ivu_frames"]["gnss_ticks"] > 200  # the IVU used a fix on most ticks
    assert h["ivu_frames"].get("alarms", 0) == 0  # GNSS and the radio agree
    log = pathlib.Path(h["work_dir"], "ivu.log").read_text().splitlines()
    fixes = [json.loads(x) for x in log if '"gnss_fix"' in x]
    assert fixes
    assert fixes[0]["source"].startswith("gpsd:/dev/pts/")
    # (Not held to the simulator's figures: the GNSS run is reported, see docs/guide/hil.md.)


def test_rsu_restarted_mid_approach(runs: dict[str, dict[str, Any]]) -> None:
    r = runs["rsu_restart"]
    _brought_to_zone_speed_and_released(r)
    h = r["hil"]
    assert h["rsu_restarted"]
    assert h["rsu_starts"] == 2
    first, second = h["rsu_seq_restarts"]
    assert second > first  # resumed past its reserved block: no sequence number reused
    assert h["ivu_frames"].get("rejected:ReplayedFrameError", 0) == 0


def test_ivu_restarted_mid_braking_comes_back_safe(runs: dict[str, dict[str, Any]]) -> None:
    """Killed (-9) while the limit is coming down; restarted: no release, no stuck limit.

    While the IVU is down (a Python process needs a second or two to start)
    the vehicle-side limiter holds the last limit, so the vehicle cannot go
    on slowing as planned: that is the cost of the outage, not of the
    restart. What the restart must do is pick the braking up again from where
    it was, never lift the limit at speed, and release it after the zone.
    """
    r = runs["ivu_restart"]
    h = r["hil"]
    assert h["ivu_restarted"]
    assert h["ivu_starts"] == 2
    kill = h["kills"]["ivu"]
    assert kill["limit_kmh"] < 100.0  # killed mid-braking, with the limit coming down
    assert kill["x_m"] < 530.0  # before the zone
    log = pathlib.Path(h["work_dir"], "ivu.log").read_text().splitlines()
    events = [json.loads(line) for line in log if line.startswith("{")]
    restored = [e for e in events if e["event"] == "state_restored"]
    assert restored
    assert restored[0]["mode"] == "BRAKING"
    assert restored[0]["last_limit_kmh"] < 100.0
    assert h["ivu_restored"]
    # no sudden release before the zone: the limit never rose faster than the restart
    # ramp (2 m/s^2; measured over 1 s windows of the rig's own steps, 5 % for jitter)
    assert h["max_limit_rise_before_zone_end_mps2"] <= 2.0 * 1.05
    assert h["rig"]["limiter_timeouts"] == 0  # back before the limiter's 5 s hold ran out
    assert r["speed_at_zone_kmh"]["max"] < kill["speed_kmh"]  # it went on braking
    assert r["speed_at_zone_kmh"]["max"] <= paper.BUMP_SPEED_MAX_KMH
    assert any(to == "ZONE" for _, to in _transitions(r))
    assert r["never_released"] == 0
    assert h["exit_codes"] == {"rsu": 0, "ivu": 0}


def test_burst_drops(runs: dict[str, dict[str, Any]]) -> None:
    r = runs["bursts"]
    _brought_to_zone_speed_and_released(r)
    assert r["hil"]["rig"]["dropped_burst"] >= 20


def test_forged_flood_at_ten_times_the_beacon_rate(runs: dict[str, dict[str, Any]]) -> None:
    r = runs["flood"]
    _brought_to_zone_speed_and_released(r)
    h = r["hil"]
    assert h["rig"]["forged_sent"] >= 5 * h["rig"]["forwarded"]
    rejected = {k: v for k, v in h["ivu_frames"].items() if k.startswith("rejected:")}
    assert rejected.get("rejected:BadSignatureError", 0) > 100
    assert rejected.get("rejected:UnknownSignerError", 0) > 100
    assert h["ivu_frames"]["beacons"] > 100  # the genuine beacons still got through


def test_replayed_recording(runs: dict[str, dict[str, Any]]) -> None:
    r = runs["replay"]
    _brought_to_zone_speed_and_released(r)
    h = r["hil"]
    assert h["rig"]["replayed_sent"] > 100
    stale_or_replayed = h["ivu_frames"].get("rejected:StaleFrameError", 0) + h["ivu_frames"].get(
        "rejected:ReplayedFrameError", 0
    )
    assert stale_or_replayed >= 0.8 * h["rig"]["replayed_sent"]
