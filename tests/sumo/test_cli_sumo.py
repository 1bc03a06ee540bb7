"""``rfbump sumo`` as a user runs it: a real subprocess, JSON on stdout, one-line errors."""

from __future__ import annotations

import importlib.util
import json
import pathlib
import subprocess
import sys

import pytest

pytestmark = pytest.mark.sumo

if importlib.util.find_spec("libsumo") is None:  # pragma: no cover - CI installs the extra
    pytest.skip(
        "SKIPPED LOUDLY: libsumo is not installed (pip install 'rfbump[sumo]')",
        allow_module_level=True,
    )

SMALL = """
name = "cli"
seed = 3
[road]
length_m = 700.0
[road.forward]
lanes = 2
[road.reverse]
lanes = 2
[[rsus]]
x_m = 270.0                     # the zone (and the bump site) at 350 m
[traffic]
vehicles = 20
[traffic.forward]
share = 0.5
flow_vph = 300.0
[traffic.reverse]
share = 0.5
flow_vph = 300.0
[sumo]
duration_s = 60.0
"""


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "rfbump", "sumo", *args],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def test_json_is_the_only_thing_on_stdout(tmp_path: pathlib.Path) -> None:
    scen = tmp_path / "s.toml"
    scen.write_text(SMALL, encoding="utf-8")
    out = tmp_path / "out"
    proc = _run("--scenario-file", str(scen), "--arm", "physical", "--out", str(out), "--json")
    assert proc.returncode == 0, proc.stderr
    payload = json.loads(proc.stdout)
    arm = payload["arms"]["physical"]
    assert arm["vehicles"]["arrived"] == arm["vehicles"]["demand"] > 5
    assert arm["co2_kg"] > 0
    assert (out / "report.html").stat().st_size > 10_000  # plots embedded
    assert json.loads((out / "metrics.json").read_text())["arms"]["physical"]["trips"] > 5


def test_bad_scenario_is_one_line_and_exit_2(tmp_path: pathlib.Path) -> None:
    scen = tmp_path / "bad.toml"
    scen.write_text("[road]\nlength_m = 50.0\n", encoding="utf-8")
    proc = _run("--scenario-file", str(scen), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1
    assert "road.length_m" in lines[0]


def test_unknown_key_is_named(tmp_path: pathlib.Path) -> None:
    scen = tmp_path / "bad.toml"
    scen.write_text(SMALL + "flow = 3\n", encoding="utf-8")
    proc = _run("--scenario-file", str(scen), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    assert f"{scen}: sumo: unknown key(s) flow" in proc.stderr
    assert proc.stderr.count("\n") == 1  # one line, no traceback


def test_the_former_file_format_is_named(tmp_path: pathlib.Path) -> None:
    scen = tmp_path / "old.toml"
    scen.write_text("[demand]\nduration_s = 60.0\n", encoding="utf-8")
    proc = _run("--scenario-file", str(scen), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    assert "demand: a table of the co-simulation's former file format" in proc.stderr


def test_unknown_arm_is_rejected(tmp_path: pathlib.Path) -> None:
    scen = tmp_path / "s.toml"
    scen.write_text(SMALL, encoding="utf-8")
    proc = _run("--scenario-file", str(scen), "--arm", "speedy", "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    assert "--arm" in proc.stderr


def test_gnss_positioning_is_refused_in_one_line(tmp_path: pathlib.Path) -> None:
    """The co-simulation positions by RSSI only: a file asking for GNSS says so and stops."""
    root = pathlib.Path(__file__).resolve().parents[2]
    text = (root / "scenarios" / "paper.toml").read_text(encoding="utf-8")
    scen = tmp_path / "gnss.toml"
    scen.write_text('positioning = "gnss"\n' + text, encoding="utf-8")
    proc = _run("--scenario-file", str(scen), "--arm", "rf", "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1
    assert "positioning" in lines[0]
    assert "gnss" in lines[0]
    assert "rssi" in lines[0]
