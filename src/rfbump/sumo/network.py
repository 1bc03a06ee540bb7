"""Build the SUMO network and demand of a :class:`~rfbump.sumo.scenario.SumoScenario`.

The network is written as SUMO plain XML (nodes and edges) and compiled by
``netconvert``. The road is straight along x; each carriageway is a chain of
one-way edges between the same nodes, so netconvert lays the two
carriageways side by side, the eastbound lanes at :math:`y = -(i + 1/2) w`
and the westbound ones at :math:`+(i + 1/2) w` (lane 0 outermost): SUMO's
coordinates are then the simulator's road frame (:mod:`rfbump.sim.scenario`)::

    x:  0 ---------- B0 == B1 ------------ L        (one bump site for both)
    eb: eb_0         eb_1       eb_2               (west to east)
    wb: wb_0         wb_1       wb_2               (each wb_i runs east to west)

``B0..B1`` is a bump site, as long as the physical bump. Each carriageway
may have its own bump site (``road.westbound_bump_position_m``) and the road
further sites (``road.more_bump_positions_m``), which add nodes; the edges
of each carriageway's bump sites are in :attr:`RoadNetwork.bump_edges`.
The demand is Poisson arrivals per carriageway with a class mix, drawn
from the scenario's seed; whether a vehicle carries an IVU is drawn from a
separate stream so that the demand is the same for every penetration rate.
"""

from __future__ import annotations

import math
import os
import pathlib
import shutil
import subprocess
from dataclasses import dataclass
from xml.sax.saxutils import quoteattr

import numpy as np

from rfbump.errors import BackendError, BackendUnavailableError
from rfbump.sumo.scenario import SumoScenario, VehicleClass
from rfbump.units import kmh_to_mps


def sumo_binary(name: str) -> str:
    """Path of a SUMO executable (``sumo``, ``netconvert``) from the ``sumo`` extra.

    Raises
    ------
    BackendUnavailableError
        The SUMO extra is not installed.
    """
    try:
        import sumo  # the eclipse-sumo wheel

        candidate = os.path.join(sumo.SUMO_HOME, "bin", name)
        if os.path.exists(candidate):
            return candidate
    except ImportError:
        pass
    found = shutil.which(name)
    if found is None:
        raise BackendUnavailableError(
            f"SUMO's {name!r} is not installed: pip install 'rfbump[sumo]'"
        )
    return found


@dataclass(frozen=True)
class RoadNetwork:
    """Where the generated road's parts are.

    Attributes
    ----------
    net_file
        The compiled ``.net.xml``.
    node_x_m
        x of the nodes, west to east [m].
    edges
        Carriageway -> its edges in driving order.
    bump_edges
        Carriageway -> the edges that are its bump sites, in driving order.
    bump_x_m
        Carriageway -> (west, east) x of each of its bump sites [m], in
        driving order.
    """

    net_file: pathlib.Path
    node_x_m: tuple[float, ...]
    edges: dict[str, tuple[str, ...]]
    bump_edges: dict[str, tuple[str, ...]]
    bump_x_m: dict[str, tuple[tuple[float, float], ...]]


def node_positions(scenario: SumoScenario) -> tuple[float, ...]:
    """x of the nodes [m]: the road's ends and each carriageway's bump sites."""
    road = scenario.road
    xs = {0.0, road.length_m}
    for cw in ("eastbound", "westbound"):
        for lo in road.sites_m(cw):
            xs.update((lo, lo + road.physical_bump_length_m))
    return tuple(sorted(xs))


def write_network(scenario: SumoScenario, out_dir: pathlib.Path) -> RoadNetwork:
    """Write the plain XML and run netconvert; return the network's layout.

    Raises
    ------
    BackendError
        netconvert failed (its stderr is in the message).
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    xs = node_positions(scenario)
    names = [f"n{i}" for i in range(len(xs))]
    nodes = ["<nodes>"]
    for name, x in zip(names, xs, strict=True):
        nodes.append(f'  <node id="{name}" x="{x:.2f}" y="0.00" type="priority"/>')
    nodes.append("</nodes>")
    road = scenario.road
    speed = f"{road.speed_limit_mps:.4f}"
    width = f"{road.lane_width_m:.3f}"
    lanes = road.lanes_per_direction
    edges = ["<edges>"]
    # One edge per segment and direction; both directions share the nodes so
    # that netconvert lays the carriageways side by side.
    for i in range(len(xs) - 1):
        edges.append(
            f'  <edge id="eb_{i}" from="{names[i]}" to="{names[i + 1]}" '
            f'numLanes="{lanes}" speed="{speed}" width="{width}"/>'
        )
        edges.append(
            f'  <edge id="wb_{i}" from="{names[i + 1]}" to="{names[i]}" '
            f'numLanes="{lanes}" speed="{speed}" width="{width}"/>'
        )
    edges.append("</edges>")
    nod = out_dir / "road.nod.xml"
    edg = out_dir / "road.edg.xml"
    net = out_dir / "road.net.xml"
    nod.write_text("\n".join(nodes) + "\n", encoding="utf-8")
    edg.write_text("\n".join(edges) + "\n", encoding="utf-8")
    cmd = [
        sumo_binary("netconvert"),
        "--node-files",
        str(nod),
        "--edge-files",
        str(edg),
        "--output-file",
        str(net),
        "--no-turnarounds",
        "true",
        # Keep the nodes' coordinates: the network is then in the simulator's
        # road frame (x along the road, eastbound lanes at y < 0), where the
        # RSUs' transmitters are.
        "--offset.disable-normalization",
        "true",
        "--no-warnings",
        "true",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise BackendError(f"netconvert failed: {proc.stderr.strip()[-500:]}")
    k = len(xs) - 1
    length = road.physical_bump_length_m
    east = road.sites_m("eastbound")
    west = road.sites_m("westbound")[::-1]  # driving order
    return RoadNetwork(
        net_file=net,
        node_x_m=xs,
        edges={
            "eastbound": tuple(f"eb_{i}" for i in range(k)),
            "westbound": tuple(f"wb_{i}" for i in reversed(range(k))),
        },
        bump_edges={
            "eastbound": tuple(f"eb_{xs.index(lo)}" for lo in east),
            "westbound": tuple(f"wb_{xs.index(lo)}" for lo in west),
        },
        bump_x_m={
            "eastbound": tuple((lo, lo + length) for lo in east),
            "westbound": tuple((lo, lo + length) for lo in west),
        },
    )


@dataclass(frozen=True)
class DemandVehicle:
    """One vehicle of the generated demand."""

    vehicle_id: str
    depart_s: float
    carriageway: str
    vclass: str
    equipped: bool


def draw_demand(scenario: SumoScenario) -> list[DemandVehicle]:
    """Draw the Poisson arrivals and the mix, sorted by departure.

    Headways per carriageway are exponential with mean ``3600 / q`` [s] for a
    flow ``q`` [veh/h]; class and equipment are drawn per vehicle. Streams:
    arrivals and classes from ``seed``, equipment from ``seed + 1`` (so the
    demand does not change with the penetration rate).
    """
    demand = scenario.demand
    rng = np.random.default_rng([scenario.seed, 0])
    rng_equip = np.random.default_rng([scenario.seed, 1])
    shares = np.array([c.share for c in demand.classes])
    out: list[tuple[float, str, str]] = []
    for carriageway, flow_vph in (
        ("eastbound", demand.eastbound_vph),
        ("westbound", demand.westbound_vph),
    ):
        if flow_vph <= 0.0:
            continue
        mean_headway_s = 3600.0 / flow_vph
        # Enough headways to cover the duration with overwhelming probability.
        n_draw = int(demand.duration_s / mean_headway_s * 1.5 + 50)
        times = np.cumsum(rng.exponential(mean_headway_s, n_draw))
        times = times[times < demand.duration_s]
        kinds = rng.choice(len(demand.classes), size=len(times), p=shares)
        out.extend(
            (float(t), carriageway, demand.classes[k].name)
            for t, k in zip(times, kinds, strict=True)
        )
    out.sort()
    equipped = rng_equip.random(len(out)) < demand.penetration
    return [
        DemandVehicle(
            vehicle_id=f"{cw[0]}{i:05d}",
            depart_s=round(t, 1),
            carriageway=cw,
            vclass=kind,
            equipped=bool(eq),
        )
        for i, ((t, cw, kind), eq) in enumerate(zip(out, equipped, strict=True))
    ]


def _vtype_xml(c: VehicleClass) -> str:
    return (
        f"  <vType id={quoteattr(c.name)} vClass={quoteattr(c.vclass)} "
        f'emissionClass={quoteattr(c.emission_class)} length="{c.length_m:g}" '
        f'accel="{c.accel_mps2:g}" decel="{c.decel_mps2:g}" '
        f'maxSpeed="{kmh_to_mps(c.max_speed_kmh):.4f}" speedDev="0.1"/>'
    )


def write_routes(
    scenario: SumoScenario,
    vehicles: list[DemandVehicle],
    out_dir: pathlib.Path,
    layout: RoadNetwork,
) -> pathlib.Path:
    """Write the route file for the generated road and demand."""
    lines = ["<routes>"]
    lines.extend(_vtype_xml(c) for c in scenario.demand.classes)
    for cw in ("eastbound", "westbound"):
        lines.append(f'  <route id="r_{cw}" edges="{" ".join(layout.edges[cw])}"/>')
    for v in vehicles:
        lines.append(
            f'  <vehicle id="{v.vehicle_id}" type={quoteattr(v.vclass)} '
            f'route="r_{v.carriageway}" depart="{v.depart_s:.1f}" '
            f'departLane="best" departSpeed="max"/>'
        )
    lines.append("</routes>")
    path = out_dir / "demand.rou.xml"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


QUEUE_UPSTREAM_M = 500.0  # how far before the bump site the queue detectors reach


def write_queue_detectors(
    scenario: SumoScenario,
    layout: RoadNetwork,
    out_dir: pathlib.Path,
    speed_threshold_mps: float,
    jam_gap_m: float,
) -> pathlib.Path:
    """Lane-area (E2) detectors that measure the queue at each bump site.

    One multi-lane E2 detector per carriageway, bump site and lane, from
    :data:`QUEUE_UPSTREAM_M` before the site (at most back to the previous
    site's detector) to the end of the longer of its zone (RF) or bump
    (physical), across the edges in between. SUMO counts a vehicle as
    halting below ``speed_threshold_mps`` (for at least 1 s) and a jam as
    halting vehicles less than ``jam_gap_m`` apart; each detector writes its
    jam length every second to ``queue_e2.xml`` (read by :func:`rfbump.sumo.metrics.queue_metrics`).
    """
    road = scenario.road
    xs = layout.node_x_m
    length = road.length_m
    lines = ["<additional>"]
    for cw in ("eastbound", "westbound"):
        if cw == "eastbound":
            spans = [(xs[i], xs[i + 1]) for i in range(len(xs) - 1)]
        else:
            spans = [(length - xs[i + 1], length - xs[i]) for i in reversed(range(len(xs) - 1))]
        prev_end = 0.5
        for j, (lo, hi) in enumerate(layout.bump_x_m[cw]):
            site_x = lo
            zone = max(
                [
                    r.zone_length_m
                    for r in scenario.rsus
                    if r.carriageway == cw and math.isclose(road.site_of(r), site_x)
                ]
                + [road.physical_bump_length_m]
            )
            bump_along = lo if cw == "eastbound" else length - hi
            # From QUEUE_UPSTREAM_M before the site (or the previous site's
            # detector end) to the end of its zone or bump.
            start = max(bump_along - QUEUE_UPSTREAM_M, prev_end)
            end = min(bump_along + zone, length - 0.5)
            prev_end = end
            chosen = [
                (edge, a, b)
                for edge, (a, b) in zip(layout.edges[cw], spans, strict=True)
                if b > start and a < end
            ]
            first, last = chosen[0], chosen[-1]
            pos = max(start - first[1], 0.0)
            end_pos = min(end - last[1], last[2] - last[1] - 0.05)
            for lane in range(road.lanes_per_direction):
                lanes = " ".join(f"{edge}_{lane}" for edge, _, _ in chosen)
                lines.append(
                    f'  <laneAreaDetector id="queue_{cw}_{j}_{lane}" lanes="{lanes}" '
                    f'pos="{pos:.2f}" endPos="{end_pos:.2f}" period="1" file="queue_e2.xml" '
                    f'timeThreshold="1" speedThreshold="{speed_threshold_mps:.4f}" '
                    f'jamThreshold="{jam_gap_m:g}"/>'
                )
    lines.append("</additional>")
    path = out_dir / "queue.add.xml"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
