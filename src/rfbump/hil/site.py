"""What the rig takes from a scenario, and the agents' configuration files for a run.

The rig reads the simulator's own scenario model (:mod:`rfbump.sim.scenario`,
loaded by :func:`rfbump.scenarios.load`) and runs its first RSU serving the
forward carriageway with one vehicle of the forward flow's first class, in
the first forward lane. :func:`write_site` provisions keys and writes what
the two real agents read:

* ``settings.toml``: the RSU's zone, the zone start's surveyed position and
  bearing (as :func:`rfbump.sim.engine` announces them), and the marker when
  the run uses one;
* ``rsu.toml``: beacons to the rig's port, marker frames (if any) to a
  second port of the rig, so that each passes through its own link;
* ``survey.toml`` and ``ivu.toml``: the IVU's site table and controller
  parameters, built exactly as the simulator builds them
  (:func:`rfbump.sim.engine.make_ivu_params`: a commissioning survey of the
  scenario, the fleet's limiter lag, the ``[ivu]`` table), and GNSS through
  gpsd when the run uses it.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import socket
from dataclasses import dataclass
from typing import Any

from rfbump import paper
from rfbump.agents.provision import SiteKeys, provision_site
from rfbump.errors import ParameterError, ScenarioError
from rfbump.ivu import controller as ctl
from rfbump.ivu.geometry import offset
from rfbump.physics.vehicle import VehicleClass
from rfbump.sim.scenario import POSITIONING, RsuSpec, Scenario

CAN_GROUP = "239.74.163.2"
"""The CAN bus's multicast group (python-can ``udp_multicast``, hop limit 0: this host)."""
IVU_PARAMS = ("scenario", "default")
"""``scenario``: the simulator's IVU parameters for the scenario; ``default``: the controller's."""


@dataclass(frozen=True)
class HilSite:
    """The part of a scenario the rig runs: one RSU, one vehicle, one lane.

    Attributes
    ----------
    scenario
        The scenario, with ``positioning`` as the run uses it.
    rsu
        The RSU the rig runs (the first enabled one serving the forward carriageway).
    vehicle
        The vehicle's class (the forward flow's first).
    lane_y_m
        The vehicle's lane, lateral [m] (the first forward lane).
    speed_kmh
        The driver's desired speed [km/h] (the flow's, else the class's mean).
    """

    scenario: Scenario
    rsu: RsuSpec
    vehicle: VehicleClass
    lane_y_m: float
    speed_kmh: float

    @property
    def positioning(self) -> str:
        """How the IVU places the zone: ``rssi``, ``marker`` or ``gnss``."""
        return self.scenario.positioning

    @property
    def uses_marker(self) -> bool:
        """Whether the run has the RSU's marker transmitting."""
        return self.positioning == "marker" and self.rsu.marker is not None

    @property
    def uses_marker_lead(self) -> bool:
        """Whether the marker leads a group of two (its lead transmits too)."""
        return self.uses_marker and self.rsu.marker is not None and self.rsu.marker.lead

    @property
    def zone_start_m(self) -> float:
        """Zone start on the road [m]."""
        return self.rsu.zone_start_m

    @property
    def zone_end_m(self) -> float:
        """Zone end on the road [m]."""
        return self.rsu.zone_end_m

    @property
    def heading_deg(self) -> float:
        """The vehicle's heading: the road's bearing, forward [deg]."""
        return float(self.scenario.bearing_deg)

    def lat_lon(self, x_m: float) -> tuple[float, float]:
        """WGS84 position of the lane at ``x_m`` along the road [deg]."""
        sc = self.scenario
        return offset(sc.site_lat_deg, sc.site_lon_deg, sc.bearing_deg, x_m, -self.lane_y_m)


def hil_site(scenario: Scenario, positioning: str | None = None) -> HilSite:
    """The rig's view of ``scenario`` (``positioning`` overrides the scenario's).

    Raises
    ------
    ScenarioError
        If the scenario has no RSU serving the forward carriageway, no forward
        lane or flow, a tick the real-time loop cannot keep, or asks for a
        marker it does not have.
    """
    sc = scenario
    if positioning is not None:
        if positioning not in POSITIONING:
            raise ParameterError("positioning", positioning, ", ".join(POSITIONING))
        sc = dataclasses.replace(sc, positioning=positioning)
    rsus = [r for r in sc.rsus if r.enabled and r.carriageway > 0]
    if not rsus:
        raise ScenarioError("the HIL rig needs an enabled RSU serving the forward carriageway")
    rsu = rsus[0]
    if not sc.lanes_forward_m or sc.forward.share <= 0:
        raise ScenarioError("the HIL rig drives the forward carriageway: it has no lane or flow")
    if not 0.01 <= sc.dt_s <= 0.5:
        raise ScenarioError(f"dt_s = {sc.dt_s} (the rig ticks in real time: 0.01 .. 0.5 s)")
    if sc.positioning == "marker" and rsu.marker is None:
        raise ScenarioError(
            f"positioning = 'marker' but RSU {rsu.rsu_id} has no [rsus.marker]",
            key="positioning",
        )
    cls = sc.classes[sc.forward.mix[0][0]]
    speed = sc.forward.speed_kmh if sc.forward.speed_kmh is not None else cls.speed_mean_kmh
    lane = sc.lanes_forward_m[0]
    return HilSite(scenario=sc, rsu=rsu, vehicle=cls, lane_y_m=float(lane), speed_kmh=speed)


# ------------------------------------------------------------------------------ ports
def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A free loopback port (UDP by default)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


# ------------------------------------------------------------------------- IVU params
def ivu_setup(site: HilSite, ivu_params: str) -> tuple[ctl.IvuParams, Any]:
    """The IVU's parameters and the survey behind its site table (``None``: generic).

    ``scenario``: as :func:`rfbump.sim.engine.make_ivu_params` builds them for
    the simulator (so the two run the same controller); ``default``: the
    controller's defaults with the generic model for every RSU.
    """
    if ivu_params not in IVU_PARAMS:
        raise ParameterError("ivu_params", ivu_params, " | ".join(IVU_PARAMS))
    if ivu_params == "default":
        return ctl.IvuParams(), None
    from rfbump.sim import engine

    sc = site.scenario
    given = dict(sc.ivu)
    mode = given.get("calibration", "site")
    survey: Any = None
    if mode == "site":
        name = given.get("survey")
        if isinstance(name, str):
            from rfbump.sim.survey import load_survey

            survey = load_survey(name)
        else:
            survey = engine.survey_of(sc)
    elif mode == "ground_truth":
        survey = engine.ground_truth_survey(sc)
    return engine.make_ivu_params(sc, survey=survey), survey


def controller_table(params: ctl.IvuParams) -> dict[str, Any]:
    """The ``[controller]`` keys that give ``params`` (its scalar fields off the defaults)."""
    default = ctl.IvuParams()
    out: dict[str, Any] = {}
    for f in dataclasses.fields(ctl.IvuParams):
        if f.name == "tables":
            continue
        value = getattr(params, f.name)
        if isinstance(value, bool | int | float | str) and value != getattr(default, f.name):
            out[f.name] = value
    return out


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(float(v)) if isinstance(v, float) else str(v)
    return json.dumps(str(v))


# ------------------------------------------------------------------------------ files
@dataclass(frozen=True)
class SiteFiles:
    """The run's keys, ports and what the IVU was configured with."""

    keys: SiteKeys
    ports: dict[str, int]
    params: ctl.IvuParams
    survey_file: pathlib.Path | None


def _settings(site: HilSite) -> str:
    r = site.rsu
    sc = site.scenario
    zlat, zlon = site.lat_lon(r.zone_start_m)
    rlat, rlon = offset(sc.site_lat_deg, sc.site_lon_deg, sc.bearing_deg, r.tx.x_m, -r.tx.y_m)
    lines = [
        "version = 1",
        f"zone_speed_kmh = {float(r.zone_speed_kmh)!r}",
        f"zone_length_m = {float(r.zone_length_m)!r}",
        f"zone_offset_m = {float(r.payload_offset_m)!r}",
        f"carriageway = {round(sc.bearing_deg) % 360}",
        f"zone_lat_deg = {zlat:.7f}",
        f"zone_lon_deg = {zlon:.7f}",
        f"rsu_lat_deg = {rlat:.7f}",
        f"rsu_lon_deg = {rlon:.7f}",
    ]
    if site.uses_marker:
        m = r.marker
        assert m is not None
        lines += [
            "marker_enabled = true",
            f"marker_distance_m = {float(m.distance_m)!r}",
            f"marker_rate_hz = {float(m.rate_hz)!r}",
        ]
    return "\n".join(lines) + "\n"


def write_site(
    work: pathlib.Path,
    site: HilSite,
    *,
    ivu_params: str = "scenario",
    gpsd_port: int | None = None,
    ivu_tick_s: float | None = None,
) -> SiteFiles:
    """Provision keys and write the RSU's and IVU's configs for this run.

    ``ivu_tick_s``: the IVU agent's tick [s] (default: the scenario's ``dt_s``,
    the simulator's controller rate).
    """
    from rfbump.sim import toml_out
    from rfbump.sim.survey import survey_mapping

    sc, r = site.scenario, site.rsu
    keys = provision_site(
        work / "keys",
        rsu_id=r.rsu_id,
        min_zone_speed_kmh=min(5.0, float(r.zone_speed_kmh)),
        max_zone_length_m=max(4 * paper.ZONE_LENGTH_M, float(r.zone_length_m)),
    )
    ports = {"rig": free_port(), "marker": free_port(), "ivu": free_port(), "can": free_port()}
    (work / "settings.toml").write_text(_settings(site), encoding="utf-8")
    marker_radio = (
        f'\n[marker_radio]\nbackend = "udp"\naddress = "127.0.0.1"\nport = {ports["marker"]}\n'
        if site.uses_marker
        else ""
    )
    (work / "rsu.toml").write_text(
        "[rsu]\n"
        f"rsu_id = {r.rsu_id}\n"
        f'key_file = "{keys.rsu_key}"\ncertificate_file = "{keys.rsu_certificate}"\n'
        f'state_dir = "{work / "rsu-state"}"\nsettings_file = "{work / "settings.toml"}"\n'
        f"beacon_rate_hz = {float(sc.channel.beacon_rate_hz)!r}\ntelemetry_interval_s = 5.0\n"
        f"marker_lead = {'true' if site.uses_marker_lead else 'false'}\n"
        f'\n[radio]\nbackend = "udp"\naddress = "127.0.0.1"\nport = {ports["rig"]}\n'
        + marker_radio,
        encoding="utf-8",
    )
    params, survey = ivu_setup(site, ivu_params)
    survey_file = None
    if survey is not None:
        survey_file = work / "survey.toml"
        survey_file.write_text(toml_out.dumps(survey_mapping(survey)), encoding="utf-8")
    ctl_lines = [f"{k} = {_toml_value(v)}" for k, v in controller_table(params).items()]
    bus = (
        f'interface = "udp_multicast"\nchannel = "{CAN_GROUP}"\n'
        f"port = {ports['can']}\nhop_limit = 0\n"
    )
    gnss = ""
    if gpsd_port is not None:
        gnss = f'\n[gnss]\nbackend = "gpsd"\nhost = "127.0.0.1"\nport = {gpsd_port}\n'
    survey_line = f'survey = "{survey_file}"\n' if survey_file is not None else ""
    (work / "ivu.toml").write_text(
        "[ivu]\n"
        f'trust_roots = ["{keys.root_public}"]\nstate_dir = "{work / "ivu-state"}"\n'
        f"tick_s = {float(ivu_tick_s or sc.dt_s)!r}\nroad_start = true\n{survey_line}"
        f'\n[radio]\nbackend = "udp"\nbind_address = "127.0.0.1"\nport = {ports["ivu"]}\n'
        f'\n[vehicle]\nsource = "can"\n{bus}'
        f'\n[limiter]\nbackend = "can"\n{bus}'
        f"{gnss}"
        "\n[controller]\n" + "\n".join(ctl_lines) + "\n",
        encoding="utf-8",
    )
    return SiteFiles(keys=keys, ports=ports, params=params, survey_file=survey_file)


def check_same_controller(work: pathlib.Path, files: SiteFiles) -> None:
    """Check that the IVU agent's config gives the controller the rig meant to run.

    Raises
    ------
    ScenarioError
        If a parameter or the site table differs (a key lost on the way to TOML).
    """
    from rfbump.agents.ivu_agent import IvuConfig, tables_digest

    cfg = IvuConfig.from_file(work / "ivu.toml")
    got = cfg.controller_params()
    want = files.params
    for f in dataclasses.fields(ctl.IvuParams):
        if f.name in ("tables", "secured"):
            # secured: the agent acts on verified beacons only, as deployed; the
            # simulator has no forgeries and counts every decoded frame as verified.
            continue
        a, b = getattr(got, f.name), getattr(want, f.name)
        same = a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b))
        if not same:
            raise ScenarioError(f"the IVU agent's {f.name} = {a!r}, the simulator's {b!r}")
    if tables_digest(got.tables) != tables_digest(want.tables):
        raise ScenarioError("the IVU agent's site table differs from the simulator's")


__all__ = [
    "CAN_GROUP",
    "HilSite",
    "SiteFiles",
    "check_same_controller",
    "controller_table",
    "free_port",
    "hil_site",
    "ivu_setup",
    "write_site",
]
