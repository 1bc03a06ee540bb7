"""The rig's figures beside the simulator's for the same scenario, seed and positioning.

:func:`simulate_same` runs ``rfbump simulate``'s engine on the scenario the
rig ran (its positioning as the rig used it); :func:`compare` lines the two
up figure by figure with the tolerance within which a real-time run agrees
with the simulator (:data:`TOLERANCES`). Only a rig run that starts at the
road's start (as the simulator's vehicles do) is comparable.

Why these tolerances: the rig ticks in real time (a few ms of jitter) and
the IVU agent's tick is not aligned with the rig's steps; the channel's
draws come from the same distributions but are not the same values; and the
IVU agent pairs every beacon heard since its last tick with that tick's
odometer reading, while the simulator hands its controller each beacon at
the position it was heard (at 10 Hz the frames are some 50 ms old on
average: 1.7 m at 120 km/h). Measured on paper-450 (``data/hil_compare.toml``
and ``hil_marker.toml`` of the integration tests), the rig's IVU begins to
brake and holds the zone speed later than the simulator's in every
positioning mode: 1.7-2.3 m with the rig alone on the machine, some 5 m with
four real-time runs sharing its two cores. It then crosses the zone start
faster: alone 0.4 km/h (marker), 1.9 km/h (RSSI), 3.7 km/h (GNSS) above the
simulator's 6 km/h; loaded, 5.0-5.1 km/h (RSSI). It is the IVU agent's
tick latency: with the agent ticking every 25 ms (``--ivu-tick 0.025``)
the RSSI run crosses at 6.00 km/h and holds the zone speed 1.2-1.8 m
early, as the simulator (1.75 m). Time lost and the deceleration agree
closely. The tolerances below cover the offset seen with two runs on the
machine; ``rfbump hil --compare`` prints the figures.
"""

from __future__ import annotations

from typing import Any

from .site import HilSite

#: (key, statistic, label, tolerance): the figures compared and how close they must be.
TOLERANCES: tuple[tuple[str, str | None, str, float], ...] = (
    ("speed_at_zone_kmh", "p50", "speed at the zone start [km/h]", 5.0),
    ("max_speed_in_zone_kmh", "max", "max speed in the zone [km/h]", 5.0),
    ("ivu_zone_start_error_m", "p50", "zone speed first held, before the zone [m]", 5.0),
    ("time_lost_s", "p50", "time lost [s]", 3.0),
    ("max_decel_mps2", None, "max deceleration [m/s^2]", 0.5),
)
#: Figures that must be equal.
EQUAL = ("zone_crossings", "never_released", "false_brakings", "final_ivu_states")


def simulate_same(site: HilSite) -> dict[str, Any]:
    """The simulator's figures (``rfbump simulate --json``) for the rig's scenario."""
    from rfbump.sim import engine
    from rfbump.sim.metrics import summarize

    return summarize(engine.run(site.scenario, engine.RunOptions()))


def _get(d: dict[str, Any], key: str, stat: str | None) -> float | None:
    v = d.get(key)
    if stat is not None:
        v = v.get(stat) if isinstance(v, dict) else None
    return None if v is None else float(v)


def compare(hil: dict[str, Any], sim: dict[str, Any]) -> dict[str, Any]:
    """Each compared figure: the rig's, the simulator's, the difference and its tolerance."""
    rows = []
    for key, stat, label, tol in TOLERANCES:
        h, s = _get(hil, key, stat), _get(sim, key, stat)
        diff = None if h is None or s is None else h - s
        rows.append(
            {
                "figure": label,
                "key": key if stat is None else f"{key}.{stat}",
                "hil": h,
                "simulator": s,
                "difference": diff,
                "tolerance": tol,
                "within": (h is None and s is None) or (diff is not None and abs(diff) <= tol),
            }
        )
    equal = {k: hil.get(k) == sim.get(k) for k in EQUAL}
    return {
        "rows": rows,
        "equal": equal,
        "agree": all(r["within"] for r in rows) and all(equal.values()),
    }


def comparison_text(cmp: dict[str, Any]) -> str:
    """The comparison as a few lines of text (a statement at the end)."""

    def f(v: float | None) -> str:
        return "-" if v is None else f"{v:8.2f}"

    lines = [f"  {'figure':44s} {'HIL':>8s} {'sim':>8s} {'diff':>8s}  tolerance"]
    for r in cmp["rows"]:
        mark = "ok" if r["within"] else "OUTSIDE"
        lines.append(
            f"  {r['figure']:44s} {f(r['hil'])} {f(r['simulator'])} {f(r['difference'])}"
            f"  +-{r['tolerance']:g} {mark}"
        )
    for k, same in cmp["equal"].items():
        lines.append(f"  {k}: {'same' if same else 'DIFFERENT'}")
    lines.append(
        "  the HIL run agrees with the simulator within the stated tolerances"
        if cmp["agree"]
        else "  the HIL run does NOT agree with the simulator (see OUTSIDE / DIFFERENT)"
    )
    return "\n".join(lines)


__all__ = ["EQUAL", "TOLERANCES", "compare", "comparison_text", "simulate_same"]
