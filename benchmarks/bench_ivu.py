"""Cost of the IVU controller's ``step``: nanoseconds per vehicle-tick, batches of 1 and n.

Run: ``python benchmarks/bench_ivu.py [--ticks 50] [--n 20000] [--json]``.

Each batch drives vehicles at 100 km/h toward an RSU (the generic site model:
no site table), spread from 1.5 km before its pole to 200 m past it so that
every mode is populated; the RSSI is the generic model's profile plus 6 dB of
scatter, one frame a tick (10 Hz) with 10 % lost, and a marker pass for those
that cross the marker 200 m before the zone. The timed part is ``step`` alone
(the tick's inputs, :class:`Frames` and :class:`TickInputs`, are built before
the clock starts and timed on their own). Baseline, measured in the same run:
the same kind of vehicles stepped one at a time (a Python loop over batches of
1), which is what a per-vehicle object design costs.

Also the RSSI likelihood's power, :math:`x^{-0.7}` over a million values
like the update's: :func:`rfbump.ivu.belief.pow_neg` against ``x ** -beta``
(libm's ``pow``), compiled alike, with their largest relative difference.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from rfbump.ivu import sitetable
from rfbump.ivu.controller import Frames, IvuParams, TickInputs, init_state, step, warm_up

POLE_M = 1500.0  # the pole on the road; the zone starts 80 m past it
MARKER_M = POLE_M + 80.0 - 200.0
DT_S = 0.1
V_MPS = 100 / 3.6


def _profile() -> tuple[np.ndarray, np.ndarray]:
    tab, _ = sitetable.generic_model()
    return sitetable.u_grid(), tab[0, sitetable.T_MEAN]


def _inputs(
    n: int, k: int, x: np.ndarray, odo: np.ndarray, v: np.ndarray, rng: np.random.Generator
) -> TickInputs:
    u, mean = _profile()
    r = np.interp(x - POLE_M, u, mean) + 6.0 * rng.standard_normal(n)
    heard = np.flatnonzero((r > -93.0) & (rng.random(n) > 0.1))
    fr = Frames.make(heard, rsu_id=1, rssi_dbm=r[heard], marker_offset_m=200.0)
    crossed = (x >= MARKER_M) & (x - v * DT_S < MARKER_M)
    return TickInputs.make(
        n,
        time_s=k * DT_S,
        speed_mps=v,
        odometer_m=odo,
        frames=fr,
        marker_rsu_id=np.where(crossed, 1, -1),
        marker_odometer_m=np.where(crossed, odo - (x - MARKER_M), np.nan),
    )


def _run(n: int, ticks: int, *, seed: int = 1, warmup: int = 20) -> dict[str, float]:
    """Median seconds per tick of ``step`` and of building its inputs, for a batch of ``n``."""
    p = IvuParams()
    st = init_state(n, p)
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.0, POLE_M + 300.0, n)
    st.no_pole_before(x.copy())  # each came onto the road where it starts
    odo = x.copy()
    v = np.full(n, V_MPS)
    t_step, t_inputs = [], []
    for k in range(warmup + ticks):
        t0 = time.perf_counter()
        inp = _inputs(n, k, x, odo, v, rng)
        t1 = time.perf_counter()
        st, c = step(st, inp, p)
        t2 = time.perf_counter()
        if k >= warmup:
            t_inputs.append(t1 - t0)
            t_step.append(t2 - t1)
        v = np.clip(np.minimum(c.limit_mps, V_MPS), v - 7.0 * DT_S, v + 2.0 * DT_S)
        x += v * DT_S
        odo += v * DT_S
    return {
        "step_s": float(np.median(t_step)),
        "inputs_s": float(np.median(t_inputs)),
        "modes": float(np.unique(st.mode).size),
    }


def _baseline(n: int, ticks: int, *, seed: int = 2) -> float:
    """Median seconds per tick for ``n`` vehicles stepped one by one (batches of 1), step only."""
    p = IvuParams()
    states = [init_state(1, p) for _ in range(n)]
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.0, POLE_M + 300.0, n)
    times = []
    for k in range(ticks):
        one = [_inputs(1, k, x[i : i + 1], x[i : i + 1], np.array([V_MPS]), rng) for i in range(n)]
        t0 = time.perf_counter()
        for i in range(n):
            states[i], _ = step(states[i], one[i], p)
        times.append(time.perf_counter() - t0)
        x += V_MPS * DT_S
    return float(np.median(times))


def _pow_cost(n: int = 1 << 20, reps: int = 10) -> dict[str, float]:
    """ns per value of ``pow_neg`` and of ``**`` (the baseline), and their largest difference."""
    import numba

    from rfbump.ivu.belief import pow_neg

    @numba.njit(error_model="numpy")
    def fast(x: np.ndarray, beta: float, out: np.ndarray) -> None:
        for j in range(x.size):
            out[j] = pow_neg(x[j], beta)

    @numba.njit(error_model="numpy")
    def libm(x: np.ndarray, beta: float, out: np.ndarray) -> None:
        for j in range(x.size):
            out[j] = x[j] ** -beta

    rng = np.random.default_rng(3)
    # (1 + t)^2 sqrt(S): t a frame's squared innovation over 3 S, S 10-80 dB^2.
    x = (1.0 + rng.exponential(1.0, n)) ** 2 * np.sqrt(rng.uniform(10.0, 80.0, n))
    got: dict[str, float] = {}
    outs = {}
    for name, fn in (("pow_neg", fast), ("libm_pow", libm)):
        out = np.empty(n)
        fn(x, 0.7, out)
        times = []
        for _ in range(reps):
            t0 = time.perf_counter()
            fn(x, 0.7, out)
            times.append(time.perf_counter() - t0)
        got[f"{name}_ns_per_value"] = 1e9 * float(np.median(times)) / n
        outs[name] = out
    got["max_relative_difference"] = float(np.max(np.abs(outs["pow_neg"] / outs["libm_pow"] - 1)))
    return got


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--ticks", type=int, default=50, help="timed ticks per batch size")
    parser.add_argument("--n", type=int, default=20_000, help="large batch size")
    parser.add_argument("--baseline-n", type=int, default=200, help="vehicles in the loop baseline")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()

    warm_up()
    one = _run(1, args.ticks * 10)
    big = _run(args.n, args.ticks)
    tb = _baseline(args.baseline_n, max(3, args.ticks // 10))
    ns = 1e9
    result = {
        "batch_1": {"ns_per_vehicle_tick": ns * one["step_s"], "ticks_per_s": 1.0 / one["step_s"]},
        f"batch_{args.n}": {
            "ns_per_vehicle_tick": ns * big["step_s"] / args.n,
            "ms_per_tick": 1e3 * big["step_s"],
            "inputs_ns_per_vehicle_tick": ns * big["inputs_s"] / args.n,
            "modes_populated": int(big["modes"]),
        },
        "baseline_loop_of_batches_of_1": {
            "vehicles": args.baseline_n,
            "ns_per_vehicle_tick": ns * tb / args.baseline_n,
        },
        "speedup_vs_loop": (tb / args.baseline_n) / (big["step_s"] / args.n),
        "rssi_power": _pow_cost(),
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return
    b1, bn = result["batch_1"], result[f"batch_{args.n}"]
    base = result["baseline_loop_of_batches_of_1"]
    print("IVU controller step (belief grid + envelope), median of timed ticks")
    print(
        f"  batch of 1:        {b1['ns_per_vehicle_tick']:10.0f} ns/vehicle-tick "
        f"({b1['ticks_per_s']:.0f} ticks/s)"
    )
    print(
        f"  batch of {args.n:,}: {bn['ns_per_vehicle_tick']:10.0f} ns/vehicle-tick "
        f"({bn['ms_per_tick']:.1f} ms/tick; building the inputs "
        f"{bn['inputs_ns_per_vehicle_tick']:.0f} ns/vehicle-tick more)"
    )
    print(
        f"  baseline, Python loop over {args.baseline_n} batches of 1: "
        f"{base['ns_per_vehicle_tick']:.0f} ns/vehicle-tick"
    )
    print(
        f"  vectorized / loop: {result['speedup_vs_loop']:.0f}x; "
        f"modes populated at the end: {bn['modes_populated']}"
    )
    pw = result["rssi_power"]
    print(
        f"  RSSI likelihood's power x^-0.7: pow_neg {pw['pow_neg_ns_per_value']:.1f} ns/value, "
        f"baseline libm pow {pw['libm_pow_ns_per_value']:.1f} ns/value "
        f"(largest relative difference {pw['max_relative_difference']:.1e})"
    )


if __name__ == "__main__":
    main()
