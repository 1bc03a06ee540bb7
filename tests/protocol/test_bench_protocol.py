"""benchmarks/bench_protocol.py runs and reports the keys the issue names (no timing asserted)."""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[2]


def test_bench_json_has_the_named_keys() -> None:
    script = ROOT / "benchmarks" / "bench_protocol.py"
    result = subprocess.run(
        [sys.executable, str(script), "--seconds", "0.02", "--json"],
        capture_output=True,
        text=True,
        check=False,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    data = json.loads(result.stdout)
    for key in ("encode_per_s", "decode_per_s", "verify_per_s", "baseline_ecdsa_verify_per_s"):
        assert data[key] > 0
    assert data["frame_bytes"] == {
        "beacon_compact": 31,
        "beacon_secured": 121,
        "certificate": 127,
        "revocation_1": 98,
        "revocation_4": 122,
    }
