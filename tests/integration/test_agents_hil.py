"""The HIL rig with real RSU and IVU agent processes: the paper's approach and the faults.

All runs start together (each is a real-time ``rfbump hil`` process with its
own two agents, UDP ports and CAN multicast port), so the module takes about
as long as the slowest run (~1 min) instead of their sum.
"""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys
from typing import Any

import pytest

from rfbump import paper

pytestmark = [pytest.mark.integration, pytest.mark.slow]

pytest.importorskip(
    "can", reason="the can extra (python-can, msgpack) is needed for the rig's CAN bus"
)
pytest.importorskip("msgpack", reason="python-can's udp_multicast needs msgpack")

REPO = pathlib.Path(__file__).resolve().parents[2]
PACKAGED = REPO / "src" / "rfbump" / "scenarios" / "paper.toml"
SCENARIO = (
    PACKAGED if PACKAGED.exists() else pathlib.Path(__file__).parent / "data" / "hil_paper.toml"
)
# 180 s: the IVU holds the zone speed until the pass detector puts the zone's
# end behind (for this omnidirectional RSU some 50 m past it), then ramps up.
START = ["--start-before-rsu", "450", "--max-time", "180"]
DEFAULT_IVU = ["--ivu-params", "default"]

RUNS: dict[str, list[str]] = {
    "paper": DEFAULT_IVU,
    "rsu_restart": [*DEFAULT_IVU, "--restart-rsu-at", "4", "--restart-gap", "1.5"],
    "ivu_restart": [*DEFAULT_IVU, "--restart-ivu-below", "100", "--restart-gap", "0.2"],
    "bursts": [*DEFAULT_IVU, "--drop-burst", "2:1.5", "--drop-burst", "14:1.0"],
    "flood": [*DEFAULT_IVU, "--flood-factor", "10"],
    "replay": [*DEFAULT_IVU, "--replay-at", "12"],
}
COMPARE = pathlib.Path(__file__).parent / "data" / "hil_compare.toml"


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, Any]]:
    base = tmp_path_factory.mktemp("hil")
    procs = {}
    for name, extra in RUNS.items():
        cmd = [
            sys.executable,
            "-m",
            "rfbump",
            "hil",
            "--scenario-file",
            str(SCENARIO),
            "--json",
            "--keep",
            str(base / name),
            *START,
            *extra,
        ]
        procs[name] = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
    # The comparison run: same start as the simulator (the road's start), scenario's IVU table.
    cmd = [
        sys.executable,
        "-m",
        "rfbump",
        "hil",
        "--scenario-file",
        str(COMPARE),
        "--json",
        "--keep",
        str(base / "compare"),
        "--max-time",
        "150",
    ]
    procs["compare"] = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    out: dict[str, dict[str, Any]] = {}
    for name, proc in procs.items():
        stdout, stderr = proc.communicate(timeout=240)
        assert proc.returncode == 0, f"{name}: exit {proc.returncode}\n{stderr[-3000:]}"
        out[name] = json.loads(stdout)
    return out


def _brought_to_zone_speed_and_released(r: dict[str, Any]) -> None:
    assert r["zone_crossings"] == 1
    # 6 km/h with 0.1 km/h for the CAN command's 0.01 km/h steps and one tick of rounding
    assert r["speed_at_zone_kmh"]["max"] <= paper.BUMP_SPEED_KMH + 0.1
    assert r["max_speed_in_zone_kmh"]["max"] <= paper.BUMP_SPEED_KMH + 0.1
    assert r["never_released"] == 0
    assert r["false_brakings"] == 0
    assert r["decel_within_limit"]
    transitions = [tuple(t) for t in r["hil"]["ivu_transitions"]]
    assert any(to == "ZONE" for _, to in transitions)
    # Released, then (the served RSU now ignored) listening for the next one.
    assert any(to == "RELEASED" for _, to in transitions)
    assert transitions[-1][1] in ("RELEASED", "LISTENING")
    assert r["hil"]["exit_codes"] == {"rsu": 0, "ivu": 0}  # both agents stopped cleanly on SIGTERM


def test_paper_approach_with_real_agents(runs: dict[str, dict[str, Any]]) -> None:
    """Done-when: 120 km/h to the zone speed at the zone, then released, both agents real."""
    r = runs["paper"]
    _brought_to_zone_speed_and_released(r)
    assert r["hil"]["rig"]["forwarded"] > 100
    assert r["hil"]["ivu_frames"]["beacons"] > 100
    # the simulator's metric keys are all there (for comparison with `rfbump simulate --json`)
    for key in (
        "speed_at_zone_kmh",
        "never_released",
        "false_brakings",
        "trigger_error_m",
        "final_ivu_states",
        "time_lost_s",
        "max_decel_mps2",
    ):
        assert key in r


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

    While the IVU is down (a Python process needs ~2 s to start here) the
    vehicle-side limiter holds the last limit, so the vehicle cannot go on
    slowing and may reach the zone faster than the zone speed: that is the
    cost of the outage, not of the restart. What the restart must do is pick
    the braking up again from where it was, never lift the limit at speed,
    and release it after the zone.
    """
    r = runs["ivu_restart"]
    h = r["hil"]
    assert h["ivu_restarted"]
    assert h["ivu_starts"] == 2
    kill = h["kills"]["ivu"]
    assert kill["limit_kmh"] < 100.0  # it was killed mid-braking, with the limit coming down
    assert kill["x_m"] < 880.0  # before the zone
    log = pathlib.Path(h["work_dir"], "ivu.log").read_text().splitlines()
    events = [json.loads(line) for line in log if line.startswith("{")]
    restored = [e for e in events if e["event"] == "state_restored"]
    assert restored[0]["mode"] == "BRAKING"
    assert restored[0]["last_limit_kmh"] < 100.0
    assert h["ivu_restored"]
    # no sudden release before the zone: the limit never rose faster than the release ramp
    # (measured by the rig over 1 s windows of its own ticks: 5 % for the jitter between
    # the IVU's clock and the rig's)
    assert h["max_limit_rise_before_zone_end_mps2"] <= 2.0 * 1.05
    assert h["rig"]["limiter_timeouts"] == 0  # back before the limiter's 3 s hold ran out
    # it went on braking after the restart
    assert r["speed_at_zone_kmh"]["max"] < kill["speed_kmh"]
    assert any(to == "ZONE" for _, to in (tuple(t) for t in h["ivu_transitions"]))
    # and lets the zone go afterwards, by odometry. (Issue 5's release rule: the
    # RSSI's peak fell in the outage, so the pass detector counts its 20 dB drop
    # from the lower RSSI it sees after the restart; the release comes late, some
    # 350 m past the RSU, and may still be ramping up when the car leaves the
    # 1400 m road: late, never early.)
    assert any(to == "RELEASING" for _, to in (tuple(t) for t in h["ivu_transitions"]))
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
    assert stale_or_replayed >= 0.9 * h["rig"]["replayed_sent"] * 0.9


def test_hil_agrees_with_the_simulator(runs: dict[str, dict[str, Any]]) -> None:
    """The same scenario through `rfbump simulate` and through the rig: the same outcome."""
    sim = subprocess.run(
        [sys.executable, "-m", "rfbump", "simulate", "--scenario-file", str(COMPARE), "--json"],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    s = json.loads(sim.stdout)
    h = runs["compare"]
    missing = set(s) - set(h)
    assert not missing, f"HIL output lacks the simulator's keys {sorted(missing)}"
    for key in ("zone_crossings", "never_released", "false_brakings", "final_ivu_states"):
        assert h[key] == s[key], key
    # within the noise of a real-time loop (ticks jitter, ~0.1-0.2 s of loop latency)
    assert abs(h["speed_at_zone_kmh"]["p50"] - s["speed_at_zone_kmh"]["p50"]) <= 1.0
    assert abs(h["max_speed_in_zone_kmh"]["max"] - s["max_speed_in_zone_kmh"]["max"]) <= 1.0
    assert abs(h["max_decel_mps2"] - s["max_decel_mps2"]) <= 0.5
