"""``rfbump simulate``: JSON keys, reports on disk, bad input as one line and exit 2."""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass

import pyarrow.parquet as pq
import pytest

from rfbump.cli.main import main


@dataclass
class Result:
    returncode: int
    stdout: str
    stderr: str


@pytest.fixture
def run(capsys: pytest.CaptureFixture[str]) -> Callable[..., Result]:
    """The CLI's entry point in this process (fast); the exit code from SystemExit."""

    def _run(*args: str) -> Result:
        code = 0
        try:
            main(list(args))
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
        out = capsys.readouterr()
        return Result(code, out.out, out.err)

    return _run


def test_real_process_json_and_one_line_error() -> None:
    ok = subprocess.run(
        [sys.executable, "-m", "rfbump", "simulate", "--json"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert ok.returncode == 0, ok.stderr
    assert json.loads(ok.stdout)["vehicles"] == 1
    bad = subprocess.run(
        [sys.executable, "-m", "rfbump", "simulate", "--channel", "okumura"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert bad.returncode == 2
    assert bad.stderr.strip().splitlines() == [bad.stderr.strip()]
    assert "Traceback" not in bad.stderr


def test_json_has_the_issue_keys(run: Callable[..., Result]) -> None:
    r = run("simulate", "--json", "--speed-kmh", "100")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    for key in (
        "vehicles",
        "share_at_or_below_12kmh",
        "false_brakings",
        "never_released",
        "max_decel_mps2",
    ):
        assert key in out
    assert set(out["speed_at_zone_kmh"]) >= {"p50", "p95", "max"}
    assert set(out["trigger_error_m"]) >= {"p50", "p95"}
    assert out["vehicles"] == 1
    assert out["max_decel_mps2"] <= 7.0 + 1e-9


def test_quick_flags_change_the_run(run: Callable[..., Result], tmp_path: pathlib.Path) -> None:
    r = run(
        "simulate",
        "--json",
        "--vehicles",
        "6",
        "--independent",
        "--channel",
        "log_distance",
        "--shadowing-db",
        "4",
        "--seed",
        "9",
        "--positioning",
        "rssi",
        "--out",
        str(tmp_path),
    )
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["vehicles"] == 6
    assert out["seed"] == 9
    for name in (
        "report.html",
        "summary.json",
        "events.parquet",
        "traces.parquet",
        "speed_vs_distance.png",
        "rssi.png",
        "distributions.png",
    ):
        assert (tmp_path / name).stat().st_size > 0, name
    events = pq.read_table(tmp_path / "events.parquet").to_pydict()
    assert events["event"].count("entered") == 6
    assert "zone_entered" in events["event"]
    traces = pq.read_table(tmp_path / "traces.parquet")
    assert {
        "x_m",
        "speed_mps",
        "limit_mps",
        "rssi_dbm",
        "distance_estimate_m",
        "state_name",
    } <= set(traces.column_names)
    html = (tmp_path / "report.html").read_text(encoding="utf-8")
    assert "data:image/png;base64" in html


def test_list_scenarios(run: Callable[..., Result]) -> None:
    r = run("simulate", "--list-scenarios")
    assert r.returncode == 0
    assert {"paper", "highway", "wet_trucks", "two_rsus"} <= set(r.stdout.split())


def test_bad_input_is_one_line_and_exit_2(
    run: Callable[..., Result], tmp_path: pathlib.Path
) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[channel]\nfading = "ricean"\n', encoding="utf-8")
    for args in (
        ("simulate", "--scenario-file", str(bad)),
        ("simulate", "--channel", "okumura"),
        ("simulate", "--estimator", "guess"),
        ("simulate", "--speed-kmh", "-5"),
        ("simulate", "--vehicles", "0"),  # was a traceback from the engine
        ("simulate", "--seed", "-1"),  # was numpy's ValueError
        ("simulate", "--seed", str(2**63)),
    ):
        r = run(*args)
        assert r.returncode == 2, (args, r.stderr)
        assert "Traceback" not in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "traffic.vehicles" in run("simulate", "--vehicles", "0").stderr
    assert "seed = -1" in run("simulate", "--seed", "-1").stderr
    r = run("simulate", "--scenario-file", str(bad))
    assert str(bad) in r.stderr
    assert "channel.fading" in r.stderr
    assert "rician" in r.stderr


def test_shares_print_as_percentages_that_never_round_a_failure_up() -> None:
    from rfbump.report.simio import fmt_share, summary_rows

    assert fmt_share(1.0) == "100 %"
    assert fmt_share(0.99995) == "99.99 %"  # one failure in 20,000 is not 100 %
    assert fmt_share(0.996) == "99.60 %"
    assert fmt_share(None) == "n/a"
    rows = dict(summary_rows({"share_at_or_below_12kmh": 0.99995, "false_brakings": 0}))
    assert rows["share at or below 12 km/h at the zone"] == "99.99 %"
    assert rows["false brakings"] == 0


def test_trace_vehicle_traces_just_that_one_and_the_same_ticks(
    run: Callable[..., Result], tmp_path: pathlib.Path
) -> None:
    base = ("simulate", "--json", "--vehicles", "8", "--independent", "--seed", "3")
    one, first = tmp_path / "one", tmp_path / "first"
    r = run(*base, "--trace", "0", "--trace-vehicle", "6", "--out", str(one))
    assert r.returncode == 0, r.stderr
    r = run(*base, "--trace", "7", "--out", str(first))
    assert r.returncode == 0, r.stderr
    alone = pq.read_table(one / "traces.parquet").to_pydict()
    assert set(alone["vehicle"]) == {6}
    among = pq.read_table(first / "traces.parquet").to_pydict()
    rows = [k for k, vid in enumerate(among["vehicle"]) if vid == 6]
    assert len(alone["time_s"]) == len(rows) > 100
    cols = ("x_m", "limit_mps", "rssi_dbm", "ivu_zone_low_m", "ivu_weight", "distance_estimate_m")
    for col in cols:
        assert pytest.approx([among[col][k] for k in rows], nan_ok=True) == alone[col], col
    # The IVU's belief placed a zone for the vehicle (its risk-quantile start, on the
    # odometer), and that start stood ahead of it when the limit first acted.
    zlo, odo = alone["ivu_zone_low_m"], alone["odometer_m"]
    k0 = next(k for k, z in enumerate(zlo) if z == z)
    assert zlo[k0] > odo[k0]


def test_trace_vehicle_out_of_range_is_one_line(run: Callable[..., Result]) -> None:
    r = run("simulate", "--vehicles", "3", "--independent", "--trace-vehicle", "3")
    assert r.returncode == 2
    assert "trace_ids" in r.stderr
    assert "0..2" in r.stderr
    assert "Traceback" not in r.stderr
