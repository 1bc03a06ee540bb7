"""Simulator throughput: vehicle-RSU-steps per second, memory per vehicle, SUMO for scale.

A *vehicle-RSU-step* is one vehicle against one RSU for one time step with
everything on: geometry, 3GPP highway path loss, the yagi pattern,
Gudmundson shadowing, Rician fading, NLOSv blockage, the frame error draw,
the IVU controller (``rfbump.ivu.controller.step``: belief grid and envelope) and the
vehicle dynamics. Only links the engine actually computes are counted (its
``vehicle_rsu_steps``); links it skipped as out of radio range are reported
apart (``skipped_out_of_range``; 0 here: every vehicle is within range of the
one RSU).

Each size runs ``engine.run`` once in this process (1 core) and once with
``workers=2`` (2 cores: a process pool over chunks of vehicles; the wall time
includes starting the pool). Rates are links per wall-clock second; ``runs``
also gives them per CPU-second of the processes involved (``per_cpu_s``), which
the machine's other load disturbs less. Both runs use the same chunks, so their results
must be identical (checked, ``identical_across_cores``). On the 1-core run the
time spent inside the controller's ``step`` is measured by wrapping it
(``controller_share``).

Measured in the same run, for comparison:

- a per-object Python baseline (one Python object per vehicle, a simplified
  step: path loss, shadowing, Rician fading, 3-tap filter, speed law,
  kinematics);
- the engine with the controller replaced by a stub that returns a constant
  limit (*not a simulation*: what everything but the controller costs);
- SUMO's own stepping rate (libsumo) for the same numbers of vehicles, when
  the ``sumo`` extra is installed: standing queues on parallel 25 km
  four-lane roads, counting only the vehicles SUMO actually inserted.

Run: ``python benchmarks/bench_sim.py [--json] [--quick] [--sizes 1e3,1e5]``.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import resource
import sys
import tempfile
import time
from dataclasses import replace
from typing import Any

import numpy as np


def _scenario(n: int, ticks: int) -> Any:
    from rfbump import scenarios

    sc = scenarios.load("highway")
    return replace(
        sc,
        vehicles=n,
        rsus=(sc.rsus[0],),
        max_time_s=ticks * sc.dt_s,
        forward=replace(sc.forward, share=1.0, entry_m=700.0),
        reverse=replace(sc.reverse, share=0.0),
    )


def _chunk(n: int) -> int:
    # Two chunks at least, so that two cores have something to share.
    return max(1, min(8192, -(-n // 2)))


def _warm_up() -> None:
    # Compile (or load from Numba's cache) the kernels outside the timings.
    from rfbump.sim import engine

    engine.run(_scenario(64, 5), engine.RunOptions(independent=True))


def engine_rate(n: int, ticks: int, workers: int) -> dict[str, Any]:
    """One engine run: rate, links computed and skipped, controller share (1 worker)."""
    from rfbump.ivu import controller
    from rfbump.sim import engine
    from rfbump.sim.metrics import summarize

    sc = _scenario(n, ticks)
    real = controller.step
    spent = [0.0]

    def timed(state: Any, inputs: Any, params: Any) -> Any:
        t0 = time.perf_counter()
        out = real(state, inputs, params)
        spent[0] += time.perf_counter() - t0
        return out

    if workers == 1:
        engine.ivu.step = timed  # type: ignore[attr-defined]
    try:
        cpu0 = _cpu_s()
        t0 = time.perf_counter()
        res = engine.run(
            sc, engine.RunOptions(independent=True, chunk_vehicles=_chunk(n), workers=workers)
        )
        el = time.perf_counter() - t0
        cpu = _cpu_s() - cpu0
    finally:
        engine.ivu.step = real  # type: ignore[attr-defined]
    return {
        "value": res.vehicle_rsu_steps / el,
        "per_cpu_s": res.vehicle_rsu_steps / cpu,
        "pairs": res.vehicle_rsu_steps,
        "skipped": res.skipped_vehicle_rsu_steps,
        "seconds": el,
        "controller_share": spent[0] / el if workers == 1 else None,
        "summary": summarize(res),
    }


def _cpu_s() -> float:
    # CPU seconds of this process and of its finished children (the pool's
    # workers are joined when engine.run returns): less sensitive to the
    # machine's other load than wall time.
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def stub_controller_rate(n: int, ticks: int) -> float:
    """Engine rate with the controller replaced by a constant (everything else as is)."""
    from rfbump.ivu import controller
    from rfbump.sim import engine

    real = controller.step

    def stub(state: Any, inputs: Any, params: Any) -> Any:
        m = inputs.time_s.shape[0]
        cmd = controller.Commands(
            limit_mps=np.full(m, params.release_limit_mps),
            state=np.zeros(m, dtype=np.int8),
            prev_state=np.zeros(m, dtype=np.int8),
            changed=np.zeros(m, dtype=bool),
            distance_estimate_m=np.full(m, np.nan),
            distance_sigma_m=np.full(m, np.nan),
            direction=np.zeros(m, dtype=np.int8),
            rsu_id=np.full(m, -1, dtype=np.int64),
            alarm=np.zeros(m, dtype=bool),
            fallback=np.zeros(m, dtype=bool),
        )
        return state, cmd

    engine.ivu.step = stub  # type: ignore[attr-defined]
    try:
        sc = _scenario(n, ticks)
        t0 = time.perf_counter()
        res = engine.run(sc, engine.RunOptions(independent=True, chunk_vehicles=_chunk(n)))
        el = time.perf_counter() - t0
    finally:
        engine.ivu.step = real  # type: ignore[attr-defined]
    return res.vehicle_rsu_steps / el


def _peak_rss_bytes() -> int:
    # VmHWM belongs to this process's address space (ru_maxrss, by contrast, is
    # carried over fork and exec from the parent on Linux, so a child spawned
    # after a big run would report the parent's peak).
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _rss_child(n: int, q: Any) -> None:
    from rfbump.sim import engine

    _warm_up()
    sc = _scenario(n, 3)
    before = _peak_rss_bytes()
    engine.run(sc, engine.RunOptions(independent=True))
    after = _peak_rss_bytes()
    q.put((before, after))


def peak_rss_per_vehicle(n: int) -> float:
    """Growth of peak RSS [bytes] over the imported, warmed-up baseline, divided by n."""
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=_rss_child, args=(n, q))
    p.start()
    before, after = q.get(timeout=1800)
    p.join()
    return (after - before) / n


# --- the per-object Python baseline --------------------------------------------------


class _Car:
    __slots__ = ("buf", "shadow", "trig", "v", "x")

    def __init__(self, x: float, v: float) -> None:
        self.x, self.v, self.shadow, self.trig = x, v, 0.0, False
        self.buf = [-100.0, -100.0, -100.0]


def python_baseline(n: int, ticks: int) -> float:
    """Element-steps per second of a per-object Python step (simplified model)."""
    import random

    rnd = random.Random(1)
    cars = [_Car(-800.0 + rnd.random() * 100, 30.0) for _ in range(n)]
    rho = math.exp(-3.0 / 25.0)
    k = 10**0.6
    los, sc = math.sqrt(k / (k + 1)), math.sqrt(0.5 / (k + 1))
    t0 = time.perf_counter()
    for _ in range(ticks):
        for c in cars:
            d = max(abs(c.x), 1.0)
            pl = 40.05 + 20.0 * math.log10(d)
            c.shadow = rho * c.shadow + 3.0 * math.sqrt(1 - rho * rho) * rnd.gauss(0, 1)
            re, im = los + sc * rnd.gauss(0, 1), sc * rnd.gauss(0, 1)
            rssi = 18.0 - pl + c.shadow + 10 * math.log10(re * re + im * im + 1e-12)
            c.buf = [c.buf[1], c.buf[2], rssi]
            f = (c.buf[0] + c.buf[1] + c.buf[2]) / 3.0
            if f > -60.0:
                c.trig = True
            if c.trig:
                c.v = max(c.v - 0.7, 1.67)
            c.x += c.v * 0.1
    return n * ticks / (time.perf_counter() - t0)


# --- SUMO ------------------------------------------------------------------------------


def sumo_rate(n: int, steps: int) -> tuple[float, int] | None:
    """SUMO vehicle-steps per second (libsumo) and the vehicles it held, for n vehicles.

    Standing queues (10 m apart, four lanes) on parallel 25 km roads, inserted
    front to back so that every insertion is safe; then ``steps`` steps of
    0.1 s are timed, counting the vehicles SUMO reports in each.
    """
    import contextlib

    try:
        # libsumo prints a version warning on stdout, which would break --json.
        with contextlib.redirect_stdout(sys.stderr):
            import libsumo
            import sumolib  # noqa: F401
    except ImportError:
        return None
    import shutil
    import subprocess

    netgen = shutil.which("netgenerate") or os.path.join(
        os.path.dirname(sys.executable), "netgenerate"
    )
    sumo_bin = shutil.which("sumo") or os.path.join(os.path.dirname(sys.executable), "sumo")
    if not os.path.exists(netgen) or not os.path.exists(sumo_bin):
        return None
    lanes, length, spacing = 4, 25_000.0, 10.0
    per_road = int(lanes * ((length - 20.0) // spacing))
    roads = max(2, -(-n // per_road))
    with tempfile.TemporaryDirectory() as d:
        net = os.path.join(d, "road.net.xml")
        subprocess.run(
            [
                netgen,
                "--grid",
                "--grid.x-number",
                "2",
                "--grid.y-number",
                str(roads),
                "--grid.x-length",
                str(length),
                "--default.lanenumber",
                str(lanes),
                "--default.speed",
                "33.3",
                "-o",
                net,
            ],
            check=True,
            capture_output=True,
        )
        libsumo.start(
            [
                sumo_bin,
                "-n",
                net,
                "--step-length",
                "0.1",
                "--no-step-log",
                "true",
                "--no-warnings",
                "true",
            ]
        )
        try:
            libsumo.vehicletype.copy("DEFAULT_VEHTYPE", "car")
            libsumo.vehicletype.setMaxSpeed("car", 33.3)
            for j in range(roads):
                libsumo.route.add(f"r{j}", [f"A{j}B{j}"])
            for i in range(n):
                j, q = divmod(i, per_road)
                libsumo.vehicle.add(
                    f"v{i}",
                    f"r{j}",
                    typeID="car",
                    depart="now",
                    departPos=str(length - spacing - (q // lanes) * spacing),
                    departLane=str(q % lanes),
                    departSpeed="0",
                )
            # Let SUMO insert them (a few steps), then time.
            for _ in range(50):
                libsumo.simulationStep()
                if libsumo.vehicle.getIDCount() >= 0.99 * n:
                    break
            held = libsumo.vehicle.getIDCount()
            t0 = time.perf_counter()
            count = 0
            for _ in range(steps):
                libsumo.simulationStep()
                count += libsumo.vehicle.getIDCount()
            el = time.perf_counter() - t0
        finally:
            libsumo.close()
    return (count / el, held) if el > 0 else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--quick", action="store_true", help="1e3 and 1e5 vehicles only")
    ap.add_argument("--sizes", type=str, default=None, help="comma-separated vehicle counts")
    ap.add_argument("--no-sumo", action="store_true", help="skip the SUMO comparison")
    ap.add_argument(
        "--pairs", type=float, default=2e7, help="links to simulate per run (sets the ticks)"
    )
    args = ap.parse_args()
    sizes = [1_000, 100_000] if args.quick else [1_000, 100_000, 1_000_000]
    if args.sizes:
        sizes = [int(float(s)) for s in args.sizes.split(",")]
    ticks = {n: max(20, min(300, int(args.pairs // n))) for n in sizes}
    _warm_up()
    rates: list[dict[str, Any]] = []
    runs: list[dict[str, Any]] = []
    for n in sizes:
        one = engine_rate(n, ticks[n], 1)
        two = engine_rate(n, ticks[n], 2)
        same = one["summary"] == two["summary"] and one["pairs"] == two["pairs"]
        rates.append({"cores": 1, "vehicles": n, "value": one["value"]})
        rates.append({"cores": 2, "vehicles": n, "value": two["value"]})
        runs.append(
            {
                "vehicles": n,
                "ticks": ticks[n],
                "vehicle_rsu_steps_computed": one["pairs"],
                "skipped_out_of_range": one["skipped"],
                "controller_share_1_core": one["controller_share"],
                "seconds": {"1": one["seconds"], "2": two["seconds"]},
                "per_cpu_s": {"1": one["per_cpu_s"], "2": two["per_cpu_s"]},
                "identical_across_cores": same,
            }
        )
        if not args.json:
            print(
                f"engine {n:>9,} vehicles x {ticks[n]} ticks: {one['value'] / 1e6:6.2f} M/s "
                f"on 1 core ({one['controller_share']:.0%} in the controller), "
                f"{two['value'] / 1e6:6.2f} M/s on 2 ({one['per_cpu_s'] / 1e6:.2f} and "
                f"{two['per_cpu_s'] / 1e6:.2f} M per CPU-second); {one['pairs']:,} links computed, "
                f"{one['skipped']:,} skipped out of range; "
                f"results identical on 1 and 2 cores: {same}",
                flush=True,
            )
    stub_n = min(100_000, max(sizes))
    stub = stub_controller_rate(stub_n, ticks.get(stub_n, 100))
    rss_n = max(sizes)
    rss = peak_rss_per_vehicle(rss_n)
    base = python_baseline(1_000, 50)
    sumo: list[dict[str, Any]] = []
    if not args.no_sumo:
        for n in sizes:
            r = sumo_rate(n, 10)
            if r is None:
                break
            sumo.append({"vehicles": n, "held": r[1], "value": r[0]})
            if not args.json:
                print(f"SUMO (libsumo) {n:>9,} vehicles: {r[0] / 1e6:.2f} M vehicle-steps/s")
    out = {
        "vehicle_rsu_steps_per_s": rates,
        "peak_rss_bytes_per_vehicle": rss,
        "peak_rss_vehicles": rss_n,
        "sumo_vehicle_steps_per_s": sumo or None,
        "runs": runs,
        "stub_controller_steps_per_s": {"vehicles": stub_n, "value": stub},
        "baseline_python_objects_steps_per_s": base,
        "numba": _have_numba(),
    }
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"peak RSS per vehicle ({rss_n:,} vehicles): {rss:,.0f} bytes")
    print(
        f"engine with the controller replaced by a constant ({stub_n:,} vehicles, "
        f"not a simulation): {stub / 1e6:.2f} M/s on 1 core"
    )
    print(f"baseline, per-object Python (1e3 vehicles): {base / 1e6:.2f} M element-steps/s")
    if not sumo and not args.no_sumo:
        print("SUMO (libsumo): not installed")


def _have_numba() -> bool:
    from rfbump.sim import kernels

    return bool(kernels.HAVE_NUMBA)


if __name__ == "__main__":
    main()
