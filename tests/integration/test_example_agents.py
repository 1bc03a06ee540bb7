"""The README's first run of the agents, with the shipped ``examples/agents/`` files.

As a newcomer types it: the README's key commands in a fresh folder, then the
RSU and the IVU agent as real processes on the example configurations (their
UDP port moved to a free one, so that the test cannot meet another agent), and
their status afterwards: the RSU beaconed at about 10 Hz and the IVU verified
its signed beacons (over UDP without RSSI, so it never braked).
"""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import socket
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples" / "agents"


def _rfbump(cwd: pathlib.Path, *args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    return subprocess.run(
        [sys.executable, "-m", "rfbump", *args],
        cwd=cwd, env=env, capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_the_example_agents_run_as_the_readme_says(tmp_path: pathlib.Path) -> None:
    shutil.copytree(EXAMPLES, tmp_path / "examples" / "agents")
    port = _free_udp_port()
    for name in ("rsu.toml", "ivu.toml"):
        f = tmp_path / "examples" / "agents" / name
        text = f.read_text(encoding="utf-8")
        assert "port = 47474" in text
        f.write_text(text.replace("port = 47474", f"port = {port}"), encoding="utf-8")
    (tmp_path / "keys").mkdir()
    for cmd in (
        "beacon keygen --out keys/root.key.pem",
        "beacon keygen --out keys/rsu7.key.pem",
        "beacon issue-cert --root keys/root.key.pem --rsu-key keys/rsu7.key.pem --rsu-id 7 "
        "--out keys/rsu7.cert.pem",
    ):
        done = _rfbump(tmp_path, *cmd.split())
        assert done.returncode == 0, done.stderr
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    rsu = subprocess.Popen(
        [sys.executable, "-m", "rfbump", "rsu", "run", "--config", "examples/agents/rsu.toml",
         "--duration", "6"],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    ivu = _rfbump(tmp_path, "ivu", "run", "--config", "examples/agents/ivu.toml", "--duration", "5")
    _, rsu_err = rsu.communicate(timeout=60)
    assert rsu.returncode == 0, rsu_err
    assert ivu.returncode == 0, ivu.stderr
    r, v = (
        json.loads(_rfbump(tmp_path, a, "status", "--config", f"examples/agents/{a}.toml",
                           "--json").stdout)
        for a in ("rsu", "ivu")
    )  # fmt: skip
    assert r["rsu_id"] == 7
    assert r["beacons_sent"] >= 40  # 10 Hz for about 6 s
    assert v["counts"]["beacons"] >= 20  # verified against the root key
    assert v["counts"]["beacons"] == v["counts"]["beacons_without_rssi"]  # UDP: no RSSI
    assert v["limit_kmh"] == 120.0  # so it never braked
    # the logs went where the example says, beside the states
    assert (tmp_path / "out" / "agents" / "rsu7.log").stat().st_size > 0
    assert (tmp_path / "out" / "agents" / "ivu.log").stat().st_size > 0
