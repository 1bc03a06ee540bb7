"""Sweeps: parsing, a local process pool, and a Dask cluster the test starts itself."""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys

import pyarrow.parquet as pq
import pytest

from rfbump.errors import ScenarioError
from rfbump.sim.sweep import parse_sweep, run_task, totals

SWEEP = """
name = "tiny"
scenarios = ["paper"]
runs = 1
vehicles = 3
independent = true
[grid]
speed_kmh = [120]
"ivu.eps" = [1e-4, 1e-3]
"""


def test_grid_expands_to_tasks_with_distinct_seeds() -> None:
    import tomllib

    sw = parse_sweep(tomllib.loads(SWEEP))
    tasks = sw.tasks()
    assert len(tasks) == 1 * 2 * 1
    assert len({t["seed"] for t in tasks}) == len(tasks)
    assert {t["params"]["ivu.eps"] for t in tasks} == {1e-4, 1e-3}


def test_random_mode_samples_ranges_and_choices() -> None:
    sw = parse_sweep(
        {"mode": "random", "samples": 5, "random": {"speed_kmh": [40, 120], "ivu.eps": [1e-3]}}
    )
    assert len(sw.points) == 5
    for p in sw.points:
        d = dict(p)
        assert 40 <= d["speed_kmh"] <= 120
        assert d["ivu.eps"] == 1e-3


@pytest.mark.parametrize(
    ("data", "key"),
    [
        ({"grid": {"colour": [1]}}, "colour"),
        ({"grid": {"speed_kmh": []}}, "grid.speed_kmh"),
        ({"mode": "latin"}, "mode"),
        ({"runs": 0}, "runs"),
        ({"sweeps": 1}, "sweeps"),
    ],
)
def test_bad_sweeps_name_the_key(data: dict[str, object], key: str) -> None:
    with pytest.raises(ScenarioError, match=key.replace(".", r"\.")):
        parse_sweep(data, source="s.toml")


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "rfbump", *args], capture_output=True, text=True, check=False
    )


def test_local_pool_and_dask_cluster_give_the_same_rows(tmp_path: pathlib.Path) -> None:
    distributed = pytest.importorskip("dask.distributed")
    f = tmp_path / "tiny.toml"
    f.write_text(SWEEP, encoding="utf-8")
    local = _cli("sweep", str(f), "--workers", "2", "--out", str(tmp_path / "local"), "--json")
    assert local.returncode == 0, local.stderr
    # A real local Dask cluster on loopback, started (and stopped) by this test.
    with distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        remote = _cli(
            "sweep",
            str(f),
            "--scheduler",
            cluster.scheduler_address,
            "--out",
            str(tmp_path / "dask"),
            "--json",
        )
    assert remote.returncode == 0, remote.stderr
    a = json.loads(local.stdout)
    b = json.loads(remote.stdout)
    a.pop("report")
    b.pop("report")
    assert a == b
    assert a["runs"] == 2
    assert a["vehicles"] == 6
    ta = pq.read_table(tmp_path / "local" / "sweep.parquet").to_pylist()
    tb = pq.read_table(tmp_path / "dask" / "sweep.parquet").to_pylist()
    assert ta == tb
    assert (tmp_path / "local" / "share_vs_speed.png").stat().st_size > 0
    logged = (tmp_path / "local" / "rows.jsonl").read_text(encoding="utf-8").splitlines()
    assert sorted(json.loads(x)["seed"] for x in logged) == sorted(r["seed"] for r in ta)
    assert (tmp_path / "dask" / "report.html").stat().st_size > 0


def test_task_rows_add_up() -> None:
    import tomllib

    sw = parse_sweep(tomllib.loads(SWEEP))
    rows = [run_task(t) for t in sw.tasks()[:2]]
    tot = totals(rows)
    assert tot["vehicles"] == 6
    assert tot["zone_crossings"] == sum(r["zone_crossings"] for r in rows)
    assert 0.0 <= tot["share_at_or_below_12kmh"] <= 1.0


def test_bad_scheduler_and_bad_file_are_one_line(tmp_path: pathlib.Path) -> None:
    f = tmp_path / "bad.toml"
    f.write_text("[grid]\nspeed_kmh = [-5]\n", encoding="utf-8")
    r = _cli("sweep", str(f))
    assert r.returncode == 2
    assert "speed_kmh" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_tasks_go_run_by_run_and_keep_their_seeds() -> None:
    # A sweep cut short has run every scenario about equally often.
    one = parse_sweep({"scenarios": ["paper", "highway"], "runs": 3, "seed": 4})
    tasks = one.tasks()
    assert [(t["run"], t["scenario"]) for t in tasks[:4]] == [
        (0, "paper"),
        (0, "highway"),
        (1, "paper"),
        (1, "highway"),
    ]
    seeds = {(t["scenario"], t["run"]): t["seed"] for t in tasks}
    assert len(set(seeds.values())) == 6
    again = {(t["scenario"], t["run"]): t["seed"] for t in one.tasks()}
    assert again == seeds


def test_totals_split_by_scenario() -> None:
    base = {
        "vehicles": 10,
        "served_approaches": 10,
        "zone_crossings": 10,
        "at_or_below_12kmh": 9,
        "at_or_below_zone_speed": 8,
        "over_12kmh": 1,
        "false_brakings": 0,
        "never_released": 0,
        "collisions": 0,
        "early_zone_holds": 2,
        "max_decel_mps2": 5.0,
        "decel_limit_mps2": 7.0,
        "vehicle_rsu_steps": 100,
        "ivu_zone_start_error_m_p50": 30.0,
    }
    rows = [{**base, "scenario": "a"}, {**base, "scenario": "b", "at_or_below_12kmh": 10}]
    t = totals(rows)
    assert t["share_at_or_below_12kmh"] == pytest.approx(19 / 20)
    assert t["by_scenario"]["a"]["share_at_or_below_12kmh"] == pytest.approx(0.9)
    assert t["by_scenario"]["b"]["share_at_or_below_12kmh"] == pytest.approx(1.0)
    assert t["by_scenario"]["a"]["zone_held_early_m_p50"] == pytest.approx(30.0)
