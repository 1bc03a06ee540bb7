"""Cost of the co-simulation against SUMO's own cost of the same traffic.

Runs of the same generated network, demand, SUMO options and seed, in this
process, one after the other (libsumo holds one simulation at a time); each
time is its stepping loop only (start-up and reading SUMO's output files
excluded):

- ``cosim``: the ``rf`` arm of :func:`rfbump.sumo.runner.run_arm` (reading
  every vehicle's position and speed, recording, the simulator's radio
  kernels and the IVU controller's step, :func:`rfbump.ivu.controller.step`,
  for the equipped vehicles, ``setMaxSpeed`` when a limit changes);
- ``replay``: plain ``libsumo.simulationStep()`` that replays the
  co-simulation's ``setMaxSpeed`` commands at the same steps: SUMO then
  drives exactly the same traffic (checked: the trips' durations match) with
  none of rfbump's work, and with the same SUMO outputs (tripinfo,
  statistics, emission and SSM devices, and the queue detectors every arm
  runs, :func:`rfbump.sumo.runner._queue_detectors`). This is the
  like-with-like baseline: *the IVU's added cost* is ``cosim / replay - 1``,
  the issue's target at most +50 %;
- ``replay_no_detectors``: the replay without the queue detectors: the
  baseline of sessions 2 and 3, whose figures left the detectors' cost (a
  SUMO output every arm has, not the IVU's work) in "the IVU's added cost";
- ``replay_observed``: the replay that also reads every vehicle's position
  and speed each step as the co-simulation does (libsumo getters): what
  handing the traffic over costs, as part of the IVU's added cost;
- ``replay_subscribed``: the same read through subscriptions, as the
  co-simulation did until session 4 (for comparison);
- ``plain``: plain stepping of the demand with no control at all (vehicles
  never slow down, so SUMO itself, its SSM device above all, works less; not
  like with like).

Each figure is the best of ``--repeat`` runs; CPU time (this process's) is
the one to read on a shared machine, where wall time also counts other jobs'
turns. SUMO's SSM device (surrogate safety measures) dominates SUMO's own
cost when the IVU's slow zone packs vehicles together; ``--no-ssm`` runs
everything without it to show the figure on a lighter SUMO.

The kernels (Numba) are compiled or loaded from their cache before each
co-simulation's timed loop starts (:meth:`rfbump.sumo.runner._RfControl.compile`).

Usage: ``python benchmarks/bench_sumo.py [--vph 2400] [--duration 300]
[--length 1200] [--repeat 2] [--no-ssm] [--json]``
"""

from __future__ import annotations

import argparse
import bisect
import itertools
import json
import os
import pathlib
import tempfile
import time
from dataclasses import replace
from typing import Any

import numpy as np

from rfbump.sumo import metrics as sm
from rfbump.sumo.runner import (
    MAX_DRAIN_S,
    Prepared,
    _libsumo,
    _queue_detectors,
    _sumo_args,
    prepare,
    run_arm,
)
from rfbump.sumo.scenario import Demand, Road, cosim_plan, two_way_road

# name: (how the replay reads the vehicles: "" | "getters" | "subscriptions", queue detectors)
REPLAYS = {
    "replay": ("", True),
    "replay_observed": ("getters", True),
    "replay_subscribed": ("subscriptions", True),
    "replay_no_detectors": ("", False),
}


def _step_loop(
    prep: Prepared,
    out: pathlib.Path,
    ssm: bool,
    commands: list[tuple[float, str, float]],
    read: str = "",
    detectors: bool = True,
) -> tuple[float, float, int, float]:
    """Plain SUMO stepping, replaying ``commands`` (time, vehicle, max speed).

    ``read``: also read every vehicle's position and speed each step, into
    arrays as the co-simulation does, with libsumo's getters (``"getters"``,
    the co-simulation's way) or through subscriptions (``"subscriptions"``).
    ``detectors``: with the co-simulation's queue detectors (as every arm).
    Returns (wall time [s], this process's CPU time [s], vehicle-steps, CPU
    time in SUMO's step [s]).
    """
    ls = _libsumo()
    out.mkdir(parents=True, exist_ok=True)
    if detectors:
        _queue_detectors(prep, out)
    ls.start(_sumo_args(prep, out, prep.scenario.demand.duration_s + MAX_DRAIN_S, ssm=ssm))
    veh_steps = 0
    j = 0
    n = len(commands)
    veh = ls.vehicle
    set_max = veh.setMaxSpeed
    get_p, get_s = veh.getPosition, veh.getSpeed
    sub_vars = [ls.constants.VAR_POSITION, ls.constants.VAR_SPEED]
    item_p, item_s = (lambda r: r[sub_vars[0]]), (lambda r: r[sub_vars[1]])
    chain = itertools.chain.from_iterable
    ids: list[str] = []
    cpu_clock = time.process_time
    in_step = 0.0
    t0 = time.perf_counter()
    c0 = time.process_time()
    try:
        while True:
            c1 = cpu_clock()
            ls.simulationStep()
            in_step += cpu_clock() - c1
            t = ls.simulation.getTime()
            if read == "getters":
                for vid in ls.simulation.getDepartedIDList():
                    bisect.insort(ids, vid)
                for vid in ls.simulation.getArrivedIDList():
                    del ids[bisect.bisect_left(ids, vid)]
                k = len(ids)
                np.fromiter(chain(map(get_p, ids)), dtype=np.float64, count=2 * k)
                np.fromiter(map(get_s, ids), dtype=np.float64, count=k)
            elif read == "subscriptions":
                for vid in ls.simulation.getDepartedIDList():
                    veh.subscribe(vid, sub_vars)
                vals = veh.getAllSubscriptionResults().values()
                k = len(vals)
                np.fromiter(chain(map(item_p, vals)), dtype=np.float64, count=2 * k)
                np.fromiter(map(item_s, vals), dtype=np.float64, count=k)
            while j < n and commands[j][0] <= t + 1e-6:
                set_max(commands[j][1], commands[j][2])
                j += 1
            veh_steps += veh.getIDCount()
            if ls.simulation.getMinExpectedNumber() <= 0:
                break
    finally:
        ls.close()
    return time.perf_counter() - t0, time.process_time() - c0, veh_steps, in_step


def _durations(path: pathlib.Path) -> dict[str, float]:
    return {t["id"]: t["duration_s"] for t in sm.read_tripinfo(path) if t["arrival_s"] >= 0}


def _pct(a: float, b: float) -> float:
    return 100.0 * (a / b - 1.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--vph", type=float, default=2400.0, help="total flow, both directions")
    ap.add_argument("--duration", type=float, default=300.0, help="demand duration [s]")
    ap.add_argument("--length", type=float, default=1200.0, help="road length [m]")
    ap.add_argument("--repeat", type=int, default=2, help="runs of each, best kept")
    ap.add_argument("--no-ssm", action="store_true", help="leave SUMO's SSM device out")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    ssm = not args.no_ssm
    sc = cosim_plan(
        two_way_road(
            name="bench",
            road=Road(length_m=args.length, bump_position_m=args.length - 500.0),
            demand=replace(
                Demand(),
                duration_s=args.duration,
                eastbound_vph=0.6 * args.vph,
                westbound_vph=0.4 * args.vph,
            ),
        )
    )
    runs = ("cosim", *REPLAYS, "plain")
    best = dict.fromkeys(runs, float("inf"))
    cpu = dict.fromkeys(runs, float("inf"))
    in_step = dict.fromkeys(runs, float("inf"))
    split: dict[str, float] = {}
    split_cpu: dict[str, float] = {}
    steps: dict[str, float] = {}
    same = True
    with tempfile.TemporaryDirectory() as tmp:
        root = pathlib.Path(tmp)
        prep = prepare(sc, root / "net")
        for _ in range(args.repeat):
            co = run_arm(prep, "rf", ssm=ssm)
            if co.timing_s["loop_s"] < best["cosim"]:
                best["cosim"] = co.timing_s["loop_s"]
                split = co.timing_s
            if co.timing_s["loop_cpu_s"] < cpu["cosim"]:
                cpu["cosim"] = co.timing_s["loop_cpu_s"]
                split_cpu = co.timing_s
            in_step["cosim"] = min(in_step["cosim"], co.timing_s["in_sumo_cpu_s"])
            steps["cosim"] = co.timing_s["vehicle_steps"]
            for name, (read, det) in (*REPLAYS.items(), ("plain", ("", True))):
                cmds = [] if name == "plain" else co.commands
                dt, dc, nsteps, ds = _step_loop(prep, root / name, ssm, cmds, read, det)
                best[name] = min(best[name], dt)
                cpu[name] = min(cpu[name], dc)
                in_step[name] = min(in_step[name], ds)
                steps[name] = nsteps
                if name != "plain":
                    same = same and _durations(root / name / "tripinfo.xml") == co.durations_s
        vehicles = len(prep.vehicles)
    load = os.getloadavg()
    result: dict[str, Any] = {
        "ssm_device": ssm,
        "vehicles": vehicles,
        "steps": split["steps"],
        "vehicle_steps": steps,
        "replay_reproduces_cosim": same,
        "wall_s": best,
        "cpu_s": cpu,
        # the headline: the IVU's added cost against SUMO on the same traffic
        # with the same outputs, on CPU time (wall time next to it)
        "ivu_overhead_vs_replay_cpu_pct": _pct(cpu["cosim"], cpu["replay"]),
        "ivu_overhead_vs_replay_pct": _pct(best["cosim"], best["replay"]),
        # the same against the session-2/3 baseline (no queue detectors)
        "ivu_overhead_vs_replay_no_detectors_cpu_pct": _pct(
            cpu["cosim"], cpu["replay_no_detectors"]
        ),
        "queue_detectors_cpu_s": cpu["replay"] - cpu["replay_no_detectors"],
        # handing every vehicle's position and speed over, each step
        "observation_cpu_s": cpu["replay_observed"] - cpu["replay"],
        "observation_by_subscriptions_cpu_s": cpu["replay_subscribed"] - cpu["replay"],
        # CPU time inside simulationStep (best of the repeats each): SUMO's
        # step in the co-simulation against the replay that reads the same is
        # what rfbump's work between steps costs SUMO (caches)
        "in_sumo_step_cpu_s": in_step,
        "sumo_step_slower_in_cosim_cpu_s": in_step["cosim"] - in_step["replay_observed"],
        "cosim_in_sumo_cpu_s": split_cpu["in_sumo_cpu_s"],
        "cosim_in_rfbump_cpu_s": split_cpu["in_rfbump_cpu_s"],
        "rfbump_vs_replay_cpu_pct": 100.0 * split_cpu["in_rfbump_cpu_s"] / cpu["replay"],
        "cosim_in_sumo_s": split["in_sumo_s"],
        "cosim_in_rfbump_s": split["in_rfbump_s"],
        # of which in the IVU controller's step (wall); the rest is the
        # coupling (reading SUMO, radio, commands, metrics)
        "cosim_in_ivu_step_s": split["in_ivu_step_s"],
        "cosim_coupling_s": split["in_rfbump_s"] - split["in_ivu_step_s"],
        "ivu_ticks_skipped": split["ivu_ticks_skipped"],
        # cost per vehicle-step against plain, uncontrolled SUMO (other traffic)
        "per_vehicle_step_vs_plain_pct": _pct(
            best["cosim"] / steps["cosim"], best["plain"] / max(steps["plain"], 1.0)
        ),
        "target_overhead_pct": 50.0,
        "load_average_1m": load[0],
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return
    print(
        f"vehicles {vehicles}, {split['steps']:.0f} steps, SSM device {'on' if ssm else 'off'}, "
        f"best of {args.repeat}, load average {load[0]:.2f}; trips of every replay "
        f"{'identical to the co-simulation' if same else 'DIFFER FROM THE CO-SIMULATION'}"
    )
    print(f"{'run':22s} {'CPU [s]':>8s} {'wall [s]':>9s} {'in SUMO step, CPU':>18s}")
    for name in runs:
        print(f"{name:22s} {cpu[name]:8.2f} {best[name]:9.2f} {in_step[name]:18.2f}")
    print(
        f"IVU overhead     {result['ivu_overhead_vs_replay_cpu_pct']:+.0f} % CPU over SUMO on "
        f"the same traffic with the same outputs (target: at most +50 %); wall "
        f"{result['ivu_overhead_vs_replay_pct']:+.0f} %"
    )
    print(
        f"                 {result['ivu_overhead_vs_replay_no_detectors_cpu_pct']:+.0f} % CPU "
        f"against the replay without queue detectors (they cost SUMO "
        f"{result['queue_detectors_cpu_s']:+.2f} s)"
    )
    print(
        f"                 of it: reading positions and speeds "
        f"{result['observation_cpu_s']:+.2f} s (through subscriptions "
        f"{result['observation_by_subscriptions_cpu_s']:+.2f} s); SUMO's step "
        f"{result['sumo_step_slower_in_cosim_cpu_s']:+.2f} s slower inside the co-simulation; "
        f"rfbump {split_cpu['in_rfbump_cpu_s']:.2f} s "
        f"({result['rfbump_vs_replay_cpu_pct']:.0f} % of the replay)"
    )
    print(
        f"                 rfbump (wall) {split['in_rfbump_s']:.2f} s = coupling "
        f"{result['cosim_coupling_s']:.2f} s + IVU step {split['in_ivu_step_s']:.2f} s; "
        f"IVU skipped in {split['ivu_ticks_skipped']:.0f} ticks"
    )
    print(
        f"                 {result['per_vehicle_step_vs_plain_pct']:+.0f} % per vehicle-step "
        "against uncontrolled plain SUMO (not like with like)"
    )


if __name__ == "__main__":
    main()
