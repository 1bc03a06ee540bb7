"""Metrics from SUMO's own output files (tripinfo, SSM, E2 detectors, statistics).

- ``tripinfo``: travel time (``duration``), delay (``timeLoss``: time lost
  against driving at the desired speed), insertion delay, and the emission
  device's per-trip totals (``fuel_abs``, ``CO2_abs``, ``NOx_abs``, in mg).
- SSM device: conflicts whose time to collision fell below 3 s or whose
  deceleration to avoid a crash exceeded 3.35 m/s^2 (the thresholds passed
  to SUMO), their minimum TTC and maximum DRAC.
- lane-area (E2) detectors before each bump site: the jam length, i.e. the
  queue of halting vehicles (below the runner's 15 km/h threshold).
- statistic output: teleports, collisions, emergency braking.
"""

from __future__ import annotations

import math
import pathlib
import xml.etree.ElementTree as ET
from typing import Any

import numpy as np

from rfbump.errors import DataError


def _parse(path: pathlib.Path) -> ET.Element:
    try:
        return ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise DataError(f"{path}: cannot read SUMO output: {exc}") from exc


def _stats(values: list[float]) -> dict[str, float]:
    if not values:
        return {"mean": math.nan, "p50": math.nan, "p95": math.nan, "max": math.nan}
    a = np.asarray(values)
    return {
        "mean": float(a.mean()),
        "p50": float(np.percentile(a, 50)),
        "p95": float(np.percentile(a, 95)),
        "max": float(a.max()),
    }


def read_tripinfo(path: pathlib.Path) -> list[dict[str, Any]]:
    """One dict per finished trip: id, depart, arrival, duration, time loss, emissions."""
    root = _parse(path)
    trips = []
    for t in root.iter("tripinfo"):
        em = t.find("emissions")
        trips.append(
            {
                "id": t.get("id", ""),
                "type": t.get("vType", ""),
                "depart_s": float(t.get("depart", "nan")),
                "depart_delay_s": float(t.get("departDelay", "0")),
                "arrival_s": float(t.get("arrival", "-1")),
                "duration_s": float(t.get("duration", "nan")),
                "route_length_m": float(t.get("routeLength", "nan")),
                "time_loss_s": float(t.get("timeLoss", "nan")),
                "waiting_s": float(t.get("waitingTime", "0")),
                "fuel_mg": float(em.get("fuel_abs", "nan")) if em is not None else math.nan,
                "co2_mg": float(em.get("CO2_abs", "nan")) if em is not None else math.nan,
                "nox_mg": float(em.get("NOx_abs", "nan")) if em is not None else math.nan,
            }
        )
    return trips


def trip_metrics(trips: list[dict[str, Any]], carriageway_of: dict[str, str]) -> dict[str, Any]:
    """Travel time, delay, throughput and emissions, overall and per carriageway."""
    finished = [t for t in trips if t["arrival_s"] >= 0.0]

    def block(sel: list[dict[str, Any]]) -> dict[str, Any]:
        n = len(sel)
        dist_km = sum(t["route_length_m"] for t in sel) / 1000.0
        fuel_g = sum(t["fuel_mg"] for t in sel) / 1000.0
        co2_g = sum(t["co2_mg"] for t in sel) / 1000.0
        nox_g = sum(t["nox_mg"] for t in sel) / 1000.0
        return {
            "trips": n,
            "travel_time_s": _stats([t["duration_s"] for t in sel]),
            "delay_s": _stats([t["time_loss_s"] for t in sel]),
            "total_delay_veh_h": sum(t["time_loss_s"] for t in sel) / 3600.0,
            "depart_delay_s": _stats([t["depart_delay_s"] for t in sel]),
            "fuel_kg": fuel_g / 1000.0,
            "co2_kg": co2_g / 1000.0,
            "nox_g": nox_g,
            "co2_g_per_km": co2_g / dist_km if dist_km > 0 else math.nan,
            "fuel_g_per_km": fuel_g / dist_km if dist_km > 0 else math.nan,
            "nox_mg_per_km": 1000.0 * nox_g / dist_km if dist_km > 0 else math.nan,
        }

    out = block(finished)
    if finished:
        span_h = (
            max(t["arrival_s"] for t in finished) - min(t["depart_s"] for t in finished)
        ) / 3600.0
        out["throughput_vph"] = len(finished) / span_h if span_h > 0 else math.nan
    else:
        out["throughput_vph"] = 0.0
    out["by_carriageway"] = {
        cw: block([t for t in finished if carriageway_of.get(t["id"]) == cw])
        for cw in sorted(set(carriageway_of.values()))
    }
    return out


def ssm_metrics(
    path: pathlib.Path, ttc_threshold_s: float, drac_threshold_mps2: float
) -> dict[str, Any]:
    """Conflicts from the SSM device's log."""
    root = _parse(path)
    ttcs: list[float] = []
    dracs: list[float] = []
    n_conflicts = 0
    for c in root.iter("conflict"):
        n_conflicts += 1
        m = c.find("minTTC")
        if m is not None and m.get("value") not in (None, "NA"):
            ttcs.append(float(m.get("value", "nan")))
        d = c.find("maxDRAC")
        if d is not None and d.get("value") not in (None, "NA"):
            dracs.append(float(d.get("value", "nan")))
    return {
        "conflicts": n_conflicts,
        "ttc_conflicts": sum(1 for v in ttcs if v < ttc_threshold_s),
        "min_ttc_s": min(ttcs) if ttcs else math.nan,
        "ttc_p5_s": float(np.percentile(ttcs, 5)) if ttcs else math.nan,
        "drac_conflicts": sum(1 for v in dracs if v > drac_threshold_mps2),
        "max_drac_mps2": max(dracs) if dracs else math.nan,
        "ttc_threshold_s": ttc_threshold_s,
        "drac_threshold_mps2": drac_threshold_mps2,
    }


def queue_metrics(path: pathlib.Path, groups: tuple[str, ...]) -> dict[str, Any]:
    """Queue length at the bump site from the lane-area (E2) detectors [m].

    Each detector (id ``queue_<group>_<lane>``) reports every second the
    longest jam it saw (``maxJamLengthInMeters``: halting vehicles, below the
    runner's speed threshold, less than the jam gap apart). Per group
    (carriageway) the queue at a second is the longest over its lanes; the
    figures are its maximum, its 95th percentile and its mean over the run
    (zeros included), and the share of seconds with a queue.
    """
    root = _parse(path)
    per: dict[str, dict[float, float]] = {g: {} for g in groups}
    for it in root.iter("interval"):
        det = it.get("id", "")
        group = next((g for g in groups if det.startswith(f"queue_{g}_")), None)
        if group is None:
            continue
        begin = float(it.get("begin", "0"))
        jam = float(it.get("maxJamLengthInMeters", "0"))
        cur = per[group]
        cur[begin] = max(cur.get(begin, 0.0), jam)

    def block(values: list[float]) -> dict[str, float]:
        if not values:
            return {"max_m": 0.0, "p95_m": 0.0, "mean_m": 0.0, "share_queued": 0.0}
        a = np.asarray(values)
        return {
            "max_m": float(a.max()),
            "p95_m": float(np.percentile(a, 95)),
            "mean_m": float(a.mean()),
            "share_queued": float((a > 0).mean()),
        }

    out: dict[str, Any] = {"by_carriageway": {g: block(list(per[g].values())) for g in groups}}
    times = sorted(set().union(*(per[g].keys() for g in groups)))
    out.update(block([max(per[g].get(t, 0.0) for g in groups) for t in times]))
    out["samples"] = len(times)
    return out


def statistics(path: pathlib.Path) -> dict[str, Any]:
    """Vehicles loaded/inserted, teleports, collisions, emergency braking."""
    root = _parse(path)
    veh = root.find("vehicles")
    tel = root.find("teleports")
    saf = root.find("safety")

    def num(el: ET.Element | None, key: str) -> int:
        return int(float(el.get(key, "0"))) if el is not None else 0

    return {
        "loaded": num(veh, "loaded"),
        "inserted": num(veh, "inserted"),
        "running_at_end": num(veh, "running"),
        "waiting_at_end": num(veh, "waiting"),
        "teleports": num(tel, "total"),
        "collisions": num(saf, "collisions"),
        "emergency_stops": num(saf, "emergencyStops"),
        "emergency_braking": num(saf, "emergencyBraking"),
    }
