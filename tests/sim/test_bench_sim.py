"""The simulator benchmark runs and prints the keys the issue asks for (no timing asserted)."""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[2]


def test_bench_sim_json_keys() -> None:
    r = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "bench_sim.py"),
            "--json",
            "--sizes",
            "100",
            "--no-sumo",
        ],
        capture_output=True,
        text=True,
        check=False,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert {
        "vehicle_rsu_steps_per_s",
        "peak_rss_bytes_per_vehicle",
        "sumo_vehicle_steps_per_s",
    } <= set(out)
    cores = {(e["cores"], e["vehicles"]) for e in out["vehicle_rsu_steps_per_s"]}
    assert cores == {(1, 100), (2, 100)}
    assert all(r["identical_across_cores"] for r in out["runs"])
    assert out["runs"][0]["vehicle_rsu_steps_computed"] > 0
    assert all(e["value"] > 0 for e in out["vehicle_rsu_steps_per_s"])
    assert out["peak_rss_bytes_per_vehicle"] >= 0.0  # 100 vehicles may fit in pages already mapped
