"""Cost of the co-simulation against SUMO's own cost of the same traffic.

Three runs of the same generated network, demand, SUMO options and seed, in
this process, one after the other (libsumo holds one simulation at a time);
each time is its stepping loop only (start-up and reading SUMO's output files
excluded):

- ``cosim``: the ``rf`` arm of :func:`rfbump.sumo.runner.run_arm`
  (subscriptions, recording, the channel model and the IVU controller step
  for the equipped vehicles, ``setMaxSpeed`` when a limit changes);
- ``replay``: plain ``libsumo.simulationStep()`` that replays the
  co-simulation's ``setMaxSpeed`` commands at the same steps: SUMO then
  drives exactly the same traffic (checked: the trips' durations match) with
  none of rfbump's work. This is the like-with-like baseline: *the IVU's
  added cost* is ``cosim / replay - 1``, the issue's target at most +50 %;
- ``replay_subscribed``: the replay with, in addition, the co-simulation's
  subscriptions (position and speed of every vehicle) read every step: the
  part of the IVU's added cost that is SUMO computing and handing over what
  the co-simulation observes;
- ``plain``: plain stepping of the demand with no control at all (vehicles
  never slow down, so SUMO itself, its SSM device above all, works less; the
  figure of the previous session's ``+1099 %``-style comparison).

SUMO's SSM device (surrogate safety measures) dominates SUMO's own cost when
the IVU's slow zone packs vehicles together; ``--no-ssm`` runs all three
without it to show the figure on a lighter SUMO.

The kernels (Numba) are compiled or loaded from their cache before each
co-simulation's timed loop starts (:meth:`rfbump.sumo.runner._RfControl.warm_up`).

Usage: ``python benchmarks/bench_sumo.py [--vph 2400] [--duration 300]
[--length 1200] [--repeat 2] [--no-ssm] [--json]``
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import tempfile
import time
from dataclasses import replace
from typing import Any

from rfbump.sumo import metrics as sm
from rfbump.sumo.runner import MAX_DRAIN_S, Prepared, _libsumo, _sumo_args, prepare, run_arm
from rfbump.sumo.scenario import Demand, Road, SumoScenario


def _step_loop(
    prep: Prepared,
    out: pathlib.Path,
    ssm: bool,
    commands: list[tuple[float, str, float]],
    subscribe: bool = False,
) -> tuple[float, float, int]:
    """Plain SUMO stepping, replaying ``commands`` (time, vehicle, max speed).

    ``subscribe``: also subscribe every vehicle's position and speed, as the
    co-simulation does on the generated road, and fetch them every step.
    Returns (wall time [s], this process's CPU time [s], vehicle-steps).
    """
    ls = _libsumo()
    out.mkdir(parents=True, exist_ok=True)
    ls.start(_sumo_args(prep, out, prep.scenario.demand.duration_s + MAX_DRAIN_S, ssm=ssm))
    veh_steps = 0
    j = 0
    n = len(commands)
    set_max = ls.vehicle.setMaxSpeed
    sub_vars = [ls.constants.VAR_POSITION, ls.constants.VAR_SPEED]
    t0 = time.perf_counter()
    c0 = time.process_time()
    try:
        while True:
            ls.simulationStep()
            t = ls.simulation.getTime()
            if subscribe:
                for vid in ls.simulation.getDepartedIDList():
                    ls.vehicle.subscribe(vid, sub_vars)
                ls.vehicle.getAllSubscriptionResults()
            while j < n and commands[j][0] <= t + 1e-6:
                set_max(commands[j][1], commands[j][2])
                j += 1
            veh_steps += ls.vehicle.getIDCount()
            if ls.simulation.getMinExpectedNumber() <= 0:
                break
    finally:
        ls.close()
    return time.perf_counter() - t0, time.process_time() - c0, veh_steps


def _durations(path: pathlib.Path) -> dict[str, float]:
    return {t["id"]: t["duration_s"] for t in sm.read_tripinfo(path) if t["arrival_s"] >= 0}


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
    sc = SumoScenario(
        name="bench",
        road=Road(length_m=args.length, bump_position_m=args.length - 500.0),
        demand=replace(
            Demand(),
            duration_s=args.duration,
            eastbound_vph=0.6 * args.vph,
            westbound_vph=0.4 * args.vph,
        ),
    )
    runs = ("cosim", "replay", "replay_subscribed", "plain")
    best = dict.fromkeys(runs, float("inf"))
    cpu = dict.fromkeys(runs, float("inf"))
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
            steps["cosim"] = co.timing_s["vehicle_steps"]
            dt, dc, steps["replay"] = _step_loop(prep, root / "replay", ssm, co.commands)
            best["replay"] = min(best["replay"], dt)
            cpu["replay"] = min(cpu["replay"], dc)
            same = same and _durations(root / "replay" / "tripinfo.xml") == co.durations_s
            dt, dc, _ = _step_loop(prep, root / "replay_sub", ssm, co.commands, subscribe=True)
            best["replay_subscribed"] = min(best["replay_subscribed"], dt)
            cpu["replay_subscribed"] = min(cpu["replay_subscribed"], dc)
            dt, dc, steps["plain"] = _step_loop(prep, root / "plain", ssm, [])
            best["plain"] = min(best["plain"], dt)
            cpu["plain"] = min(cpu["plain"], dc)
        vehicles = len(prep.vehicles)
    load = os.getloadavg()
    result: dict[str, Any] = {
        "ssm_device": ssm,
        "vehicles": vehicles,
        "steps": split["steps"],
        "vehicle_steps": steps,
        "cosim_s": best["cosim"],
        "replay_s": best["replay"],
        "plain_s": best["plain"],
        "replay_subscribed_s": best["replay_subscribed"],
        "replay_reproduces_cosim": same,
        # the headline: the IVU's added cost against SUMO on the same traffic
        "ivu_overhead_vs_replay_pct": 100.0 * (best["cosim"] / best["replay"] - 1.0),
        # the same on this process's CPU time (best of the repeats each): on a
        # shared machine the wall-clock figure also counts other jobs' turns
        "cpu_s": cpu,
        "ivu_overhead_vs_replay_cpu_pct": 100.0 * (cpu["cosim"] / cpu["replay"] - 1.0),
        "cosim_in_sumo_cpu_s": split_cpu["in_sumo_cpu_s"],
        "cosim_in_rfbump_cpu_s": split_cpu["in_rfbump_cpu_s"],
        "rfbump_vs_replay_cpu_pct": 100.0 * split_cpu["in_rfbump_cpu_s"] / cpu["replay"],
        "cosim_in_sumo_s": split["in_sumo_s"],
        "cosim_in_rfbump_s": split["in_rfbump_s"],
        # of which in the IVU controller's step (rfbump.ivu.controller.step);
        # the rest is the coupling (reading SUMO, radio, commands, metrics)
        "cosim_in_ivu_step_s": split["in_ivu_step_s"],
        "cosim_coupling_s": split["in_rfbump_s"] - split["in_ivu_step_s"],
        # rfbump's own time (coupling + controller) against SUMO's on the same
        # traffic; the target of at most +50 % allows 50 % of the replay
        "rfbump_vs_replay_pct": 100.0 * split["in_rfbump_s"] / best["replay"],
        # SUMO's step inside the co-simulation against the replay: what the
        # subscriptions cost it, and what remains (cache and allocator
        # interference from rfbump's work between its steps)
        "sumo_slower_in_cosim_s": split["in_sumo_s"] - best["replay"],
        "subscriptions_cost_s": best["replay_subscribed"] - best["replay"],
        "rfbump_over_sumo_in_cosim_pct": 100.0 * split["in_rfbump_s"] / split["in_sumo_s"],
        "ivu_ticks_skipped": split["ivu_ticks_skipped"],
        # cost per vehicle-step against plain, uncontrolled SUMO (other traffic)
        "per_vehicle_step_vs_plain_pct": 100.0
        * ((best["cosim"] / steps["cosim"]) / (best["plain"] / max(steps["plain"], 1.0)) - 1.0),
        "target_overhead_pct": 50.0,
        "load_average_1m": load[0],
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return
    print(
        f"vehicles {vehicles}, {split['steps']:.0f} steps, SSM device {'on' if ssm else 'off'}, "
        f"load average {load[0]:.2f}"
    )
    print(
        f"co-simulation    {best['cosim']:7.2f} s  (SUMO {split['in_sumo_s']:.2f} s, "
        f"rfbump {split['in_rfbump_s']:.2f} s, of it the IVU's step {split['in_ivu_step_s']:.2f} s;"
        f" IVU skipped in "
        f"{split['ivu_ticks_skipped']:.0f} ticks)"
    )
    print(
        f"replay           {best['replay']:7.2f} s  (SUMO alone, same traffic: "
        f"{'trips identical' if same else 'TRIPS DIFFER'})"
    )
    print(
        f"replay + subs.   {best['replay_subscribed']:7.2f} s  (the replay, also fetching every "
        "vehicle's position and speed each step)"
    )
    print(f"plain SUMO       {best['plain']:7.2f} s  (no control: other, faster traffic)")
    print(
        f"IVU overhead     {result['ivu_overhead_vs_replay_pct']:+.0f} % over SUMO on the same "
        f"traffic (target: at most +50 %)"
    )
    print(
        f"                 {result['ivu_overhead_vs_replay_cpu_pct']:+.0f} % on CPU time "
        f"(co-simulation {cpu['cosim']:.2f} s, replay {cpu['replay']:.2f} s, "
        f"replay + subs. {cpu['replay_subscribed']:.2f} s; in the co-simulation SUMO "
        f"{split_cpu['in_sumo_cpu_s']:.2f} s, rfbump {split_cpu['in_rfbump_cpu_s']:.2f} s = "
        f"{result['rfbump_vs_replay_cpu_pct']:.0f} % of the replay)"
    )
    print(
        f"                 rfbump {split['in_rfbump_s']:.2f} s = coupling "
        f"{result['cosim_coupling_s']:.2f} s + IVU step {split['in_ivu_step_s']:.2f} s: "
        f"{result['rfbump_vs_replay_pct']:.0f} % of the replay"
    )
    print(
        f"                 SUMO {result['sumo_slower_in_cosim_s']:+.2f} s slower inside the "
        f"co-simulation than in the replay; subscriptions cost it "
        f"{result['subscriptions_cost_s']:+.2f} s"
    )
    print(
        f"                 {result['rfbump_over_sumo_in_cosim_pct']:+.0f} % rfbump over SUMO "
        f"inside the co-simulation run"
    )
    print(
        f"                 {result['per_vehicle_step_vs_plain_pct']:+.0f} % per vehicle-step "
        "against uncontrolled plain SUMO (not like with like)"
    )


if __name__ == "__main__":
    main()
