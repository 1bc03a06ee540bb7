"""Simulation scenarios: a validated, frozen description of one run.

Kept as one file (over 800 lines): the scenario's dataclasses and their parser are one
contract, the TOML keys the parser names in its errors being the fields; neither changes
without the other.

A scenario comes from a TOML file (parsed at the edge, see
:func:`rfbump.scenarios.load`) or from code; :func:`parse_scenario` turns the
file's mapping into a :class:`Scenario`, naming the file, the key and the
allowed values of anything wrong (:class:`rfbump.errors.ScenarioError`).
The same file drives the simulator, the SUMO co-simulation (which also reads
its ``[sumo]`` table, :mod:`rfbump.sim.cosim`) and the HIL rig.

Geometry
--------
The road runs along :math:`x` from 0 to ``road.length_m``. The ``forward``
carriageway travels toward :math:`+x`, the ``reverse`` one toward
:math:`-x`; lateral positions :math:`y` are positive to the left of the
forward direction (traffic keeps right, as in Nigeria: forward lanes have
:math:`y < 0`, reverse lanes :math:`y > 0`). An RSU serves one carriageway;
its zone starts ``zone_offset_m`` beyond it in that carriageway's direction
of travel (paper: 80 m) and lasts ``zone_length_m`` (paper: 20 m).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any

from rfbump import paper
from rfbump.errors import ParameterError, ScenarioError
from rfbump.physics.idm import IdmParams
from rfbump.physics.vehicle import DEFAULT_CLASSES, SURFACE_FRICTION, VehicleClass
from rfbump.protocol.frame import MARKER_LEAD_M
from rfbump.radio.antenna import YagiPattern
from rfbump.radio.channel import ChannelParams, Transmitter
from rfbump.radio.fading import FADING_MODELS, FadingParams
from rfbump.radio.pathloss import PATHLOSS_MODELS, PathlossParams
from rfbump.radio.per import FrameErrorModel
from rfbump.sim.cosim import CosimSpec, parse_cosim

CARRIAGEWAYS = {"forward": 1, "reverse": -1}
SIDES = ("right", "left")
#: How the IVUs of a run place a zone: the paper's RSSI alone, with the RSUs'
#: markers, or with GNSS receivers.
POSITIONING = ("rssi", "marker", "gnss")
#: Where a scenario's road is, when it does not say (on the Abuja-Kaduna road).
DEFAULT_SITE = (9.35, 7.40, 20.0)


@dataclass(frozen=True)
class MarkerSpec:
    """An RSU's short-range marker: a transmitter beside the road, aimed across it.

    Attributes
    ----------
    distance_m
        From the marker to the zone's start along the served direction [m]
        (far enough out to brake from the highest speed: ``rfbump plan``).
    lateral_m
        Distance from the road's centre line, on the served carriageway's
        right [m]; ``height_m`` its height [m].
    tx_power_dbm, gain_dbi, beamwidth_deg, front_to_back_db
        Its radio: low power, a patch of 40 degrees aimed across the road.
    rate_hz
        Frames per second. (At 100 Hz and 40 degrees the pass detector's error
        in the simulator, 2,000 passes at highway speeds: robust deviation
        0.40 m, 99.9 % within 2.0 m; at 50 Hz and 60 degrees 0.76 m and 6.4 m.)
    shadowing_db, decorrelation_m, k_factor_db
        Its own channel: shadowing over short distances, Rician fading.
    lead
        Whether the marker leads a group of two: a second, like it, stands
        :data:`rfbump.protocol.frame.MARKER_LEAD_M` before it (its frames
        say so), and the order of the two passes gives the direction of travel.
    """

    distance_m: float = 150.0
    lateral_m: float = 9.0
    height_m: float = 1.0
    tx_power_dbm: float = -10.0
    gain_dbi: float = 6.0
    beamwidth_deg: float = 40.0
    front_to_back_db: float = 20.0
    rate_hz: float = 100.0
    shadowing_db: float = 3.0
    decorrelation_m: float = 3.0
    k_factor_db: float = 6.0
    lead: bool = True

    def __post_init__(self) -> None:
        checks = (
            ("distance_m", 5.0, 5000.0),
            ("lateral_m", 0.0, 100.0),
            ("height_m", 0.1, 20.0),
            ("tx_power_dbm", -60.0, 30.0),
            ("gain_dbi", -10.0, 30.0),
            ("beamwidth_deg", 5.0, 360.0),
            ("front_to_back_db", 0.0, 60.0),
            ("rate_hz", 1.0, 1000.0),
            ("shadowing_db", 0.0, 20.0),
            ("decorrelation_m", 0.1, 1000.0),
            ("k_factor_db", -30.0, 40.0),
        )
        for name, lo, hi in checks:
            v = getattr(self, name)
            if not (lo <= v <= hi):
                raise ParameterError(f"marker.{name}", v, f"[{lo:g}, {hi:g}]")


@dataclass(frozen=True)
class GnssSpec:
    r"""The fleet's GNSS receivers, as a real one behaves (``positioning = "gnss"``).

    Errors along and across the road, per receiver: white noise
    (``white_m``) at each epoch (``rate_hz``); a bias wandering as a
    first-order Gauss-Markov process (``bias_m``, ``bias_tau_s``); multipath
    jumps (``multipath_per_min`` a minute, ``multipath_m`` each, lasting
    ``multipath_s``); no fix on the road's ``outages`` (``[[x_from, x_to]]``
    [m]: a cutting, a bridge, trees) nor for a share ``outage_share`` of the
    vehicles over their whole approach. The receiver states an accuracy of
    :math:`\sqrt{w^2 + b^2}`, blind to its jumps. A spoofer (a fault case)
    adds ``spoof_offset_m`` along the road from where the vehicle is at
    ``spoof_from_m`` (its position along the road [m]; the default: from the
    start), built up at ``spoof_drag_mps`` (0: at once).
    """

    rate_hz: float = 5.0
    white_m: float = 1.5
    bias_m: float = 2.0
    bias_tau_s: float = 60.0
    multipath_per_min: float = 1.0
    multipath_m: float = 8.0
    multipath_s: float = 4.0
    outage_share: float = 0.02
    outages: tuple[tuple[float, float], ...] = ()
    spoof_offset_m: float = 0.0
    spoof_from_m: float = -1e9
    spoof_drag_mps: float = 0.0
    course_sd_deg: float = 2.0

    def __post_init__(self) -> None:
        checks = (
            ("rate_hz", 0.1, 20.0),
            ("white_m", 0.0, 100.0),
            ("bias_m", 0.0, 100.0),
            ("bias_tau_s", 0.1, 1e5),
            ("multipath_per_min", 0.0, 60.0),
            ("multipath_m", 0.0, 500.0),
            ("multipath_s", 0.1, 600.0),
            ("outage_share", 0.0, 1.0),
            ("spoof_offset_m", -10_000.0, 10_000.0),
            ("spoof_from_m", -1e9, 1e7),
            ("spoof_drag_mps", 0.0, 1000.0),
            ("course_sd_deg", 0.0, 180.0),
        )
        for name, lo, hi in checks:
            v = getattr(self, name)
            if not (lo <= v <= hi):
                raise ParameterError(f"gnss.{name}", v, f"[{lo:g}, {hi:g}]")
        for a, b in self.outages:
            if not (math.isfinite(a) and math.isfinite(b) and a < b):
                raise ParameterError("gnss.outages", (a, b), "[x_from, x_to] with x_from < x_to")


@dataclass(frozen=True)
class RsuSpec:
    """One roadside unit and the zone it announces.

    Attributes
    ----------
    rsu_id
        Identifier carried in the beacon.
    carriageway
        +1 (forward) or -1 (reverse): the direction of travel it serves.
    tx
        Its radio (position, height, pointing, power, yagi).
    zone_speed_kmh, zone_length_m, zone_offset_m
        Payload: zone speed [km/h], zone length [m], distance from the RSU to
        the zone's start along the served direction [m].
    enabled
        A disabled RSU transmits nothing.
    announced_offset_m
        The zone offset the beacon announces [m], if it differs from the
        physical ``zone_offset_m`` (a misconfigured RSU, or an offset measured
        from where the RSSI peaks on the lane rather than from the pole).
    """

    rsu_id: int
    carriageway: int
    tx: Transmitter
    zone_speed_kmh: float = paper.BUMP_SPEED_KMH
    zone_length_m: float = paper.ZONE_LENGTH_M
    zone_offset_m: float = paper.RSU_BEFORE_BUMP_M
    enabled: bool = True
    announced_offset_m: float | None = None
    marker: MarkerSpec | None = None

    @property
    def marker_x_m(self) -> float:
        """Where the marker stands on the road [m] (NaN: no marker)."""
        if self.marker is None:
            return math.nan
        return self.zone_start_m - self.carriageway * self.marker.distance_m

    @property
    def lead_marker_x_m(self) -> float:
        """Where the marker group's lead marker stands [m] (NaN: none)."""
        if self.marker is None or not self.marker.lead:
            return math.nan
        return self.marker_x_m - self.carriageway * MARKER_LEAD_M

    @property
    def payload_offset_m(self) -> float:
        """The zone offset carried in the beacon [m]."""
        return self.zone_offset_m if self.announced_offset_m is None else self.announced_offset_m

    @property
    def zone_start_m(self) -> float:
        """Position of the zone's start on the road [m]."""
        return self.tx.x_m + self.carriageway * self.zone_offset_m

    @property
    def zone_end_m(self) -> float:
        """Position of the zone's end on the road [m]."""
        return self.zone_start_m + self.carriageway * self.zone_length_m


@dataclass(frozen=True)
class FlowSpec:
    """Traffic entering one carriageway.

    Attributes
    ----------
    share
        Share of the scenario's vehicles on this carriageway [0, 1].
    flow_vph
        Mean flow per lane [vehicles/h]; headways are shifted-exponential.
    min_headway_s
        Smallest headway [s].
    mix
        Class name -> share of vehicles (normalized).
    entry_m
        Where the vehicles enter [m] (default: the road's start for that
        direction).
    speed_kmh
        If set, every vehicle's desired speed [km/h] (else the class's
        distribution).
    """

    share: float = 1.0
    flow_vph: float = 600.0
    min_headway_s: float = 1.0
    mix: tuple[tuple[str, float], ...] = (("car", 1.0),)
    entry_m: float | None = None
    speed_kmh: float | None = None


@dataclass(frozen=True)
class Scenario:
    """One simulation run, fully specified (see the module docstring)."""

    name: str = "paper"
    description: str = ""
    seed: int = 1
    dt_s: float = 0.1
    max_time_s: float = 600.0
    road_length_m: float = 1400.0
    friction: float = paper.MU
    lanes_forward_m: tuple[float, ...] = (-1.75,)
    lanes_reverse_m: tuple[float, ...] = ()
    rsus: tuple[RsuSpec, ...] = ()
    channel: ChannelParams = field(default_factory=ChannelParams)
    vehicles: int = 1
    forward: FlowSpec = field(default_factory=FlowSpec)
    reverse: FlowSpec = field(default_factory=lambda: FlowSpec(share=0.0))
    classes: Mapping[str, VehicleClass] = field(default_factory=lambda: dict(DEFAULT_CLASSES))
    idm: IdmParams = field(default_factory=IdmParams)
    limiter_tau_s: float = 0.1
    release_speed_kmh: float = paper.MAX_SPEED_KMH
    ivu: Mapping[str, Any] = field(default_factory=dict)
    positioning: str = "rssi"
    site_lat_deg: float = DEFAULT_SITE[0]
    site_lon_deg: float = DEFAULT_SITE[1]
    bearing_deg: float = DEFAULT_SITE[2]
    gnss: GnssSpec = field(default_factory=GnssSpec)
    odometer_scale_sd: float = 0.005
    sumo: CosimSpec = field(default_factory=CosimSpec)

    def __post_init__(self) -> None:
        if self.positioning not in POSITIONING:
            raise ParameterError("positioning", self.positioning, ", ".join(POSITIONING))
        if not (-80.0 <= self.site_lat_deg <= 80.0):
            raise ParameterError("site.lat_deg", self.site_lat_deg, "[-80, 80] degrees")
        if not (-180.0 <= self.site_lon_deg <= 180.0):
            raise ParameterError("site.lon_deg", self.site_lon_deg, "[-180, 180] degrees")
        if not (0.0 <= self.bearing_deg < 360.0):
            raise ParameterError("site.bearing_deg", self.bearing_deg, "[0, 360) degrees")
        if not (0.0 <= self.odometer_scale_sd <= 0.1):
            raise ParameterError("odometer_scale_sd", self.odometer_scale_sd, "[0, 0.1]")
        checks = (
            ("dt_s", 0.001, 1.0),
            ("max_time_s", 0.01, 1e6),
            ("road_length_m", 10.0, 1e6),
            ("friction", 0.05, 1.5),
            ("limiter_tau_s", 0.001, 10.0),
            ("release_speed_kmh", 10.0, 200.0),
        )
        for name, lo, hi in checks:
            v = getattr(self, name)
            if not (lo <= v <= hi):
                raise ParameterError(name, v, f"[{lo:g}, {hi:g}]")
        if not (1 <= self.vehicles <= 100_000_000):  # none would leave nothing to measure
            raise ParameterError("traffic.vehicles", self.vehicles, "[1, 1e8]")
        if not (0 <= self.seed < 2**63):  # what numpy's generators take
            raise ParameterError("seed", self.seed, "[0, 2^63)")
        if not self.lanes_forward_m and not self.lanes_reverse_m:
            raise ParameterError("road.lanes", 0, "at least one lane on some carriageway")
        for flow, lanes, name in (
            (self.forward, self.lanes_forward_m, "forward"),
            (self.reverse, self.lanes_reverse_m, "reverse"),
        ):
            if flow.share > 0 and not lanes:
                raise ParameterError(f"traffic.{name}.share", flow.share, "0 (no lanes)")
            for cls, _ in flow.mix:
                if cls not in self.classes:
                    raise ParameterError(
                        f"traffic.{name}.mix", cls, ", ".join(sorted(self.classes))
                    )

    def with_overrides(self, **changes: Any) -> Scenario:
        """A copy with some fields replaced (validated again)."""
        return replace(self, **changes)


# --- parsing -----------------------------------------------------------------------


def _fail(source: str, key: str, message: str) -> ScenarioError:
    return ScenarioError(message, file=source, key=key)


def _table(data: Any, source: str, key: str) -> Mapping[str, Any]:
    if not isinstance(data, Mapping):
        raise _fail(source, key, f"expected a table, got {type(data).__name__}")
    return data


def _check_keys(data: Mapping[str, Any], allowed: set[str], source: str, prefix: str) -> None:
    for k in data:
        if k not in allowed:
            where = f"{prefix}.{k}" if prefix else k
            raise _fail(source, where, f"unknown key; allowed: {', '.join(sorted(allowed))}")


def _num(data: Mapping[str, Any], key: str, default: float, source: str, prefix: str) -> float:
    if key not in data:
        return float(default)
    v = data[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise _fail(source, f"{prefix}.{key}" if prefix else key, f"expected a number, got {v!r}")
    return float(v)


def _int(data: Mapping[str, Any], key: str, default: int, source: str, prefix: str) -> int:
    if key not in data:
        return default
    v = data[key]
    if isinstance(v, bool) or not isinstance(v, int):
        where = f"{prefix}.{key}" if prefix else key
        raise _fail(source, where, f"expected an integer, got {v!r}")
    return int(v)


def _str(
    data: Mapping[str, Any],
    key: str,
    default: str,
    source: str,
    prefix: str,
    choices: tuple[str, ...] | None = None,
) -> str:
    if key not in data:
        return default
    v = data[key]
    where = f"{prefix}.{key}" if prefix else key
    if not isinstance(v, str):
        raise _fail(source, where, f"expected a string, got {v!r}")
    if choices is not None and v not in choices:
        raise _fail(source, where, f"{v!r} is not allowed; allowed: {', '.join(choices)}")
    return v


def _dataclass_from(
    cls: type[Any],
    data: Mapping[str, Any],
    source: str,
    prefix: str,
    rename: Mapping[str, str] | None = None,
    **fixed: Any,
) -> Any:
    """Build a frozen dataclass from a TOML table, with typed checks per field."""
    rename = dict(rename or {})
    names = {f.name: f for f in fields(cls) if f.init and f.name not in fixed}
    allowed = {rename.get(n, n) for n in names}
    _check_keys(data, allowed, source, prefix)
    kwargs: dict[str, Any] = dict(fixed)
    inverse = {v: k for k, v in rename.items()}
    for key, value in data.items():
        fname = inverse.get(key, key)
        ftype = str(names[fname].type)
        where = f"{prefix}.{key}"
        if ftype in ("float",):
            kwargs[fname] = _num(data, key, 0.0, source, prefix)
        elif ftype == "int":
            kwargs[fname] = _int(data, key, 0, source, prefix)
        elif ftype == "bool":
            if not isinstance(value, bool):
                raise _fail(source, where, f"expected true or false, got {value!r}")
            kwargs[fname] = value
        elif ftype == "str":
            kwargs[fname] = _str(data, key, "", source, prefix)
        else:
            kwargs[fname] = value
    try:
        return cls(**kwargs)
    except ParameterError as exc:
        raise _fail(
            source,
            f"{prefix}.{exc.name.split('.')[-1]}",
            f"{exc.value!r} is out of range: allowed {exc.allowed}",
        ) from exc


def _parse_channel(data: Mapping[str, Any], source: str) -> ChannelParams:
    pl_keys = {f.name for f in fields(PathlossParams)} - {"model"}
    fade_keys = {"k_factor_db", "nakagami_m"}
    frame_keys = {f.name for f in fields(FrameErrorModel) if f.init}
    top = {
        "shadowing_db",
        "decorrelation_m",
        "site_shadowing_db",
        "site_seed",
        "site_changed",
        "detect_margin_db",
        "beacon_rate_hz",
        "rx_gain_dbi",
        "rx_loss_db",
        "other_losses_db",
        "rx_height_m",
        "receiver_sd_db",
        "freq_hz",
    }
    allowed = {"pathloss", "fading"} | pl_keys | fade_keys | frame_keys | top
    _check_keys(data, allowed, source, "channel")
    model = _str(data, "pathloss", "free_space", source, "channel", PATHLOSS_MODELS)
    fmodel = _str(data, "fading", "none", source, "channel", FADING_MODELS)
    try:
        pathloss = _dataclass_from(
            PathlossParams,
            {k: v for k, v in data.items() if k in pl_keys},
            source,
            "channel",
            model=model,
        )
        fading = _dataclass_from(
            FadingParams,
            {k: v for k, v in data.items() if k in fade_keys},
            source,
            "channel",
            model=fmodel,
        )
        frame_data = {k: v for k, v in data.items() if k in frame_keys}
        frame_data.setdefault("sensitivity_dbm", paper.RX_SENSITIVITY_DBM)
        frame = _dataclass_from(FrameErrorModel, frame_data, source, "channel")
        return _dataclass_from(  # type: ignore[no-any-return]
            ChannelParams,
            {k: v for k, v in data.items() if k in top},
            source,
            "channel",
            pathloss=pathloss,
            fading=fading,
            frame=frame,
        )
    except ParameterError as exc:
        raise _fail(
            source, exc.name, f"{exc.value!r} is out of range: allowed {exc.allowed}"
        ) from exc


def _parse_lanes(data: Mapping[str, Any], key: str, source: str) -> tuple[float, ...]:
    if key not in data:
        return ()
    table = _table(data[key], source, f"road.{key}")
    _check_keys(table, {"lanes", "lane_offsets_m"}, source, f"road.{key}")
    lanes = _int(table, "lanes", 1, source, f"road.{key}")
    if not (0 <= lanes <= 8):
        raise _fail(source, f"road.{key}.lanes", f"{lanes} is out of range: allowed [0, 8]")
    sign = -1.0 if key == "forward" else 1.0
    default = [sign * (1.75 + 3.5 * i) for i in range(lanes)]
    offsets = table.get("lane_offsets_m", default)
    if not isinstance(offsets, list) or len(offsets) != lanes:
        raise _fail(source, f"road.{key}.lane_offsets_m", f"expected a list of {lanes} numbers [m]")
    out = []
    for i, v in enumerate(offsets):
        if isinstance(v, bool) or not isinstance(v, int | float) or abs(v) > 100:
            raise _fail(
                source, f"road.{key}.lane_offsets_m[{i}]", "expected a number in [-100, 100] m"
            )
        out.append(float(v))
    return tuple(out)


_RSU_KEYS = {
    "id",
    "x_m",
    "carriageway",
    "side",
    "lateral_m",
    "height_m",
    "tx_power_dbm",
    "tx_loss_db",
    "boresight_deg",
    "tilt_deg",
    "zone_speed_kmh",
    "zone_length_m",
    "zone_offset_m",
    "enabled",
    "antenna",
    "announced_zone_offset_m",
    "marker",
}


def _parse_rsu(data: Any, index: int, source: str, road_length_m: float) -> RsuSpec:
    p = f"rsus[{index}]"
    t = _table(data, source, p)
    _check_keys(t, _RSU_KEYS, source, p)
    cw_name = _str(t, "carriageway", "forward", source, p, tuple(CARRIAGEWAYS))
    cw = CARRIAGEWAYS[cw_name]
    side = _str(t, "side", "right", source, p, SIDES)
    lateral = _num(t, "lateral_m", 6.0, source, p)
    # Right of the served direction: y < 0 for forward, y > 0 for reverse.
    y = -cw * lateral if side == "right" else cw * lateral
    x = _num(t, "x_m", road_length_m / 2, source, p)
    if not (0.0 <= x <= road_length_m):
        raise _fail(source, f"{p}.x_m", f"{x} is out of range: allowed [0, {road_length_m}] m")
    # The yagi looks back along the road at the traffic it serves.
    boresight = _num(t, "boresight_deg", 180.0 if cw > 0 else 0.0, source, p)
    antenna = _dataclass_from(
        YagiPattern,
        _table(t.get("antenna", {}), source, f"{p}.antenna"),
        source,
        f"{p}.antenna",
    )
    enabled = t.get("enabled", True)
    if not isinstance(enabled, bool):
        raise _fail(source, f"{p}.enabled", f"expected true or false, got {enabled!r}")
    tx = Transmitter(
        x_m=x,
        y_m=y,
        height_m=_num(t, "height_m", 5.0, source, p),
        boresight_deg=boresight,
        tilt_deg=_num(t, "tilt_deg", 0.0, source, p),
        tx_power_dbm=_num(t, "tx_power_dbm", paper.TX_POWER_DBM, source, p),
        tx_loss_db=_num(t, "tx_loss_db", paper.TX_CABLE_LOSS_DB, source, p),
        antenna=antenna,
    )
    if not (0.1 <= tx.height_m <= 50.0):
        raise _fail(source, f"{p}.height_m", f"{tx.height_m} is out of range: allowed [0.1, 50] m")
    if not (-30.0 <= tx.tx_power_dbm <= 40.0):
        raise _fail(
            source, f"{p}.tx_power_dbm", f"{tx.tx_power_dbm} is out of range: allowed [-30, 40] dBm"
        )
    zs = _num(t, "zone_speed_kmh", paper.BUMP_SPEED_KMH, source, p)
    if not (1.0 <= zs <= paper.BUMP_SPEED_MAX_KMH):
        raise _fail(
            source,
            f"{p}.zone_speed_kmh",
            f"{zs} is out of range: allowed [1, {paper.BUMP_SPEED_MAX_KMH:g}] km/h",
        )
    zl = _num(t, "zone_length_m", paper.ZONE_LENGTH_M, source, p)
    if not (1.0 <= zl <= 1000.0):
        raise _fail(source, f"{p}.zone_length_m", f"{zl} is out of range: allowed [1, 1000] m")
    zo = _num(t, "zone_offset_m", paper.RSU_BEFORE_BUMP_M, source, p)
    if not (0.0 <= zo <= 5000.0):
        raise _fail(source, f"{p}.zone_offset_m", f"{zo} is out of range: allowed [0, 5000] m")
    announced = None
    if "announced_zone_offset_m" in t:
        announced = _num(t, "announced_zone_offset_m", zo, source, p)
        if not (0.0 <= announced <= 5000.0):
            raise _fail(
                source,
                f"{p}.announced_zone_offset_m",
                f"{announced} is out of range: allowed [0, 5000] m",
            )
    marker = None
    if "marker" in t:
        marker = _dataclass_from(
            MarkerSpec, _table(t["marker"], source, f"{p}.marker"), source, f"{p}.marker"
        )
    return RsuSpec(
        rsu_id=_int(t, "id", index + 1, source, p),
        marker=marker,
        announced_offset_m=announced,
        carriageway=cw,
        tx=tx,
        zone_speed_kmh=zs,
        zone_length_m=zl,
        zone_offset_m=zo,
        enabled=enabled,
    )


def _parse_flow(data: Any, source: str, key: str, default_share: float) -> FlowSpec:
    p = f"traffic.{key}"
    t = _table(data, source, p)
    _check_keys(t, {"share", "flow_vph", "min_headway_s", "mix", "entry_m", "speed_kmh"}, source, p)
    share = _num(t, "share", default_share, source, p)
    if not (0.0 <= share <= 1.0):
        raise _fail(source, f"{p}.share", f"{share} is out of range: allowed [0, 1]")
    flow = _num(t, "flow_vph", 600.0, source, p)
    if not (1.0 <= flow <= 3600.0):
        raise _fail(source, f"{p}.flow_vph", f"{flow} is out of range: allowed [1, 3600] veh/h")
    hmin = _num(t, "min_headway_s", 1.0, source, p)
    if not (0.1 <= hmin <= 3600.0 / flow):
        raise _fail(
            source,
            f"{p}.min_headway_s",
            f"{hmin} is out of range: allowed [0.1, {3600.0 / flow:g}] s",
        )
    mix_t = _table(t.get("mix", {"car": 1.0}), source, f"{p}.mix")
    mix = []
    for cls, w in mix_t.items():
        if isinstance(w, bool) or not isinstance(w, int | float) or w < 0:
            raise _fail(source, f"{p}.mix.{cls}", f"expected a share >= 0, got {w!r}")
        mix.append((str(cls), float(w)))
    total = sum(w for _, w in mix)
    if total <= 0:
        raise _fail(source, f"{p}.mix", "the shares must add up to more than 0")
    entry = t.get("entry_m")
    if entry is not None:
        entry = _num(t, "entry_m", 0.0, source, p)
    speed = t.get("speed_kmh")
    if speed is not None:
        speed = _num(t, "speed_kmh", 0.0, source, p)
        if not (1.0 <= speed <= 200.0):
            raise _fail(source, f"{p}.speed_kmh", f"{speed} is out of range: allowed [1, 200] km/h")
    return FlowSpec(
        share=share,
        flow_vph=flow,
        min_headway_s=hmin,
        # Shares that already add up to 1 are kept as written (so that a
        # scenario written back as TOML reads back the same, bit for bit).
        mix=tuple((c, w if abs(total - 1.0) < 1e-9 else w / total) for c, w in mix),
        entry_m=entry,
        speed_kmh=speed,
    )


_TOP_KEYS = {
    "name",
    "description",
    "seed",
    "dt_s",
    "max_time_s",
    "limiter_tau_s",
    "release_speed_kmh",
    "road",
    "rsus",
    "channel",
    "traffic",
    "vehicles",
    "idm",
    "ivu",
    "positioning",
    "site",
    "gnss",
    "odometer_scale_sd",
    "sumo",
}


def parse_scenario(data: Mapping[str, Any], source: str = "<scenario>") -> Scenario:
    """Validate a scenario mapping (a parsed TOML file) into a :class:`Scenario`.

    Raises
    ------
    rfbump.errors.ScenarioError
        Naming ``source`` (the file), the key and the allowed values.
    """
    _check_keys(data, _TOP_KEYS, source, "")
    name = _str(data, "name", "scenario", source, "")
    road = _table(data.get("road", {}), source, "road")
    _check_keys(road, {"length_m", "surface", "friction", "forward", "reverse"}, source, "road")
    length = _num(road, "length_m", 1400.0, source, "road")
    if not (10.0 <= length <= 1e6):
        raise _fail(source, "road.length_m", f"{length} is out of range: allowed [10, 1e6] m")
    surface = _str(road, "surface", "dry", source, "road", tuple(SURFACE_FRICTION))
    friction = _num(road, "friction", SURFACE_FRICTION[surface], source, "road")
    if not (0.05 <= friction <= 1.5):
        raise _fail(source, "road.friction", f"{friction} is out of range: allowed [0.05, 1.5]")
    lanes_f = _parse_lanes(road, "forward", source) if "forward" in road else (-1.75,)
    lanes_r = _parse_lanes(road, "reverse", source)
    rsus_raw = data.get("rsus", [])
    if not isinstance(rsus_raw, list):
        raise _fail(source, "rsus", "expected an array of tables [[rsus]]")
    rsus = tuple(_parse_rsu(r, i, source, length) for i, r in enumerate(rsus_raw))
    ids = [r.rsu_id for r in rsus]
    if len(set(ids)) != len(ids):
        raise _fail(source, "rsus.id", f"RSU ids must be unique, got {ids}")
    channel = _parse_channel(_table(data.get("channel", {}), source, "channel"), source)

    classes = dict(DEFAULT_CLASSES)
    veh = _table(data.get("vehicles", {}), source, "vehicles")
    for cname, ctable in veh.items():
        base = classes.get(cname, VehicleClass(cname))
        t = _table(ctable, source, f"vehicles.{cname}")
        allowed = {f.name for f in fields(VehicleClass)} - {"name"}
        _check_keys(t, allowed, source, f"vehicles.{cname}")
        merged = {f.name: getattr(base, f.name) for f in fields(VehicleClass) if f.name != "name"}
        built = _dataclass_from(VehicleClass, t, source, f"vehicles.{cname}", name=cname)
        for k in t:
            merged[k] = getattr(built, k)
        classes[cname] = VehicleClass(cname, **merged)

    traffic = _table(data.get("traffic", {}), source, "traffic")
    _check_keys(traffic, {"vehicles", "forward", "reverse"}, source, "traffic")
    n = _int(traffic, "vehicles", 1, source, "traffic")
    fwd = _parse_flow(traffic.get("forward", {}), source, "forward", 1.0 if lanes_f else 0.0)
    rev = _parse_flow(traffic.get("reverse", {"share": 0.0}), source, "reverse", 0.0)
    for key, flow in (("forward", fwd), ("reverse", rev)):
        for cls, _ in flow.mix:
            if cls not in classes:
                raise _fail(
                    source,
                    f"traffic.{key}.mix.{cls}",
                    f"unknown class; allowed: {', '.join(sorted(classes))}",
                )
    idm = _dataclass_from(IdmParams, _table(data.get("idm", {}), source, "idm"), source, "idm")
    ivu = dict(_table(data.get("ivu", {}), source, "ivu"))
    site = _table(data.get("site", {}), source, "site")
    _check_keys(site, {"lat_deg", "lon_deg", "bearing_deg"}, source, "site")
    gnss = _parse_gnss(_table(data.get("gnss", {}), source, "gnss"), source)
    seed = _int(data, "seed", 1, source, "")  # its range: Scenario checks it
    try:
        return Scenario(
            name=name,
            description=_str(data, "description", "", source, ""),
            seed=seed,
            dt_s=_num(data, "dt_s", 0.1, source, ""),
            max_time_s=_num(data, "max_time_s", 600.0, source, ""),
            road_length_m=length,
            friction=friction,
            lanes_forward_m=lanes_f,
            lanes_reverse_m=lanes_r,
            rsus=rsus,
            channel=channel,
            vehicles=n,
            forward=fwd,
            reverse=rev,
            classes=classes,
            idm=idm,
            limiter_tau_s=_num(data, "limiter_tau_s", 0.1, source, ""),
            release_speed_kmh=_num(data, "release_speed_kmh", paper.MAX_SPEED_KMH, source, ""),
            ivu=ivu,
            positioning=_str(data, "positioning", "rssi", source, "", POSITIONING),
            site_lat_deg=_num(site, "lat_deg", DEFAULT_SITE[0], source, "site"),
            site_lon_deg=_num(site, "lon_deg", DEFAULT_SITE[1], source, "site"),
            bearing_deg=_num(site, "bearing_deg", DEFAULT_SITE[2], source, "site"),
            gnss=gnss,
            odometer_scale_sd=_num(data, "odometer_scale_sd", 0.005, source, ""),
            sumo=parse_cosim(_table(data.get("sumo", {}), source, "sumo"), source),
        )
    except ParameterError as exc:
        raise _fail(
            source, exc.name, f"{exc.value!r} is out of range: allowed {exc.allowed}"
        ) from exc


def _parse_gnss(t: Mapping[str, Any], source: str) -> GnssSpec:
    outages_raw = t.get("outages", [])
    rest = {k: v for k, v in t.items() if k != "outages"}
    if not isinstance(outages_raw, list):
        raise _fail(source, "gnss.outages", "expected a list of [x_from, x_to] pairs [m]")
    outages = []
    for i, pair in enumerate(outages_raw):
        ok = (
            isinstance(pair, list)
            and len(pair) == 2
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in pair)
            and all(math.isfinite(v) for v in pair)
            and pair[0] < pair[1]
        )
        if not ok:
            raise _fail(source, f"gnss.outages[{i}]", "expected [x_from, x_to] with x_from < x_to")
        outages.append((float(pair[0]), float(pair[1])))
    spec: GnssSpec = _dataclass_from(GnssSpec, rest, source, "gnss", outages=tuple(outages))
    return spec


# --- overrides (CLI quick flags and sweep parameters) --------------------------------

OVERRIDE_KEYS = (
    "speed_kmh",
    "friction",
    "shadowing_db",
    "decorrelation_m",
    "channel",
    "fading",
    "k_factor_db",
    "beacon_rate_hz",
    "vehicles",
    "seed",
    "positioning",
    "ivu.<field>",
)


def override(scenario: Scenario, key: str, value: Any) -> Scenario:
    """A copy of ``scenario`` with one parameter changed (a quick flag or a sweep axis).

    Keys: see :data:`OVERRIDE_KEYS`; ``speed_kmh`` fixes every vehicle's speed,
    ``channel`` is the path-loss model, ``ivu.<field>`` any controller parameter.

    Raises
    ------
    rfbump.errors.ParameterError
        For an unknown key or a value out of range.
    """
    ch = scenario.channel
    if key == "speed_kmh":
        v = float(value)
        if not (1.0 <= v <= 200.0):
            raise ParameterError("speed_kmh", value, "[1, 200] km/h")
        return replace(
            scenario,
            forward=replace(scenario.forward, speed_kmh=v),
            reverse=replace(scenario.reverse, speed_kmh=v),
        )
    if key == "friction":
        return replace(scenario, friction=float(value))
    if key == "shadowing_db":
        return replace(scenario, channel=replace(ch, shadowing_db=float(value)))
    if key == "decorrelation_m":
        return replace(scenario, channel=replace(ch, decorrelation_m=float(value)))
    if key == "beacon_rate_hz":
        return replace(scenario, channel=replace(ch, beacon_rate_hz=float(value)))
    if key == "channel":
        return replace(
            scenario, channel=replace(ch, pathloss=replace(ch.pathloss, model=str(value)))
        )
    if key == "fading":
        return replace(scenario, channel=replace(ch, fading=replace(ch.fading, model=str(value))))
    if key == "k_factor_db":
        return replace(
            scenario, channel=replace(ch, fading=replace(ch.fading, k_factor_db=float(value)))
        )
    if key.startswith("ivu."):
        return replace(scenario, ivu={**dict(scenario.ivu), key[4:]: value})
    if key == "vehicles":
        return replace(scenario, vehicles=int(value))
    if key == "seed":
        return replace(scenario, seed=int(value))
    if key == "positioning":
        mode = str(value)
        if mode == "marker" and not any(r.marker is not None for r in scenario.rsus):
            raise ParameterError(
                "positioning", mode, "rssi or gnss here: no RSU of this scenario has a marker"
            )
        return replace(scenario, positioning=mode)
    raise ParameterError("parameter", key, ", ".join(OVERRIDE_KEYS))
