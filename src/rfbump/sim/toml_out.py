"""Writing scenarios (and other mappings) back as TOML.

:func:`scenario_mapping` turns a :class:`~rfbump.sim.scenario.Scenario` into
the mapping :func:`~rfbump.sim.scenario.parse_scenario` reads, so that
``parse_scenario(scenario_mapping(s)) == s`` (a test keeps it), and
:func:`dumps` writes such a mapping as TOML: tables, arrays of tables, inline
tables for small mappings of numbers, strings, integers, booleans and floats
(written with :func:`repr`, which round-trips exactly). Nothing else is
needed here, so no TOML-writing dependency is taken.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import fields
from typing import Any

from rfbump.physics.vehicle import DEFAULT_CLASSES, VehicleClass
from rfbump.radio.antenna import YagiPattern
from rfbump.sim import cosim
from rfbump.sim.scenario import FlowSpec, RsuSpec, Scenario

_BARE = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-")


def _key(k: str) -> str:
    return k if k and set(k) <= _BARE else _string(k)


def _string(s: str) -> str:
    out = ['"']
    for ch in s:
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\t":
            out.append("\\t")
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        r = repr(v)
        return r if ("." in r or "e" in r or "n" in r) else r + ".0"
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, Mapping):
        return "{ " + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + " }"
    if isinstance(v, Sequence):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def _is_table(v: Any) -> bool:
    return isinstance(v, Mapping) and not getattr(v, "_inline", False)


def _is_table_array(v: Any) -> bool:
    return (
        isinstance(v, Sequence)
        and not isinstance(v, str)
        and len(v) > 0
        and all(isinstance(x, Mapping) for x in v)
    )


class Inline(dict[str, Any]):
    """A mapping written as an inline table (``mix = { car = 0.7 }``)."""

    _inline = True


def dumps(data: Mapping[str, Any], header: str = "") -> str:
    """The TOML text of ``data`` (nested mappings become tables)."""
    lines: list[str] = [f"# {h}" if h else "#" for h in header.splitlines()] if header else []

    def emit(table: Mapping[str, Any], path: list[str]) -> None:
        for k, v in table.items():
            if not _is_table(v) and not _is_table_array(v):
                lines.append(f"{_key(k)} = {_value(v)}")
        for k, v in table.items():
            if _is_table(v):
                sub = [*path, _key(k)]
                lines.append("")
                lines.append(f"[{'.'.join(sub)}]")
                emit(v, sub)
            elif _is_table_array(v):
                sub = [*path, _key(k)]
                for item in v:
                    lines.append("")
                    lines.append(f"[[{'.'.join(sub)}]]")
                    emit(item, sub)

    emit(data, [])
    return "\n".join(lines).lstrip("\n") + "\n"


def _dataclass_diff(obj: Any, default: Any, skip: tuple[str, ...] = ()) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in fields(obj):
        if not f.init or f.name in skip or f.name.startswith("_"):
            continue
        v = getattr(obj, f.name)
        if v != getattr(default, f.name):
            out[f.name] = v
    return out


def _rsu(r: RsuSpec) -> dict[str, Any]:
    cw = r.carriageway
    right = -cw * r.tx.y_m >= 0.0
    out: dict[str, Any] = {
        "id": r.rsu_id,
        "x_m": r.tx.x_m,
        "carriageway": "forward" if cw > 0 else "reverse",
        "side": "right" if right else "left",
        "lateral_m": abs(r.tx.y_m),
        "height_m": r.tx.height_m,
        "tx_power_dbm": r.tx.tx_power_dbm,
        "tx_loss_db": r.tx.tx_loss_db,
        "boresight_deg": r.tx.boresight_deg,
        "tilt_deg": r.tx.tilt_deg,
        "zone_speed_kmh": r.zone_speed_kmh,
        "zone_length_m": r.zone_length_m,
        "zone_offset_m": r.zone_offset_m,
        "enabled": r.enabled,
    }
    if r.announced_offset_m is not None:
        out["announced_zone_offset_m"] = r.announced_offset_m
    antenna = _dataclass_diff(r.tx.antenna, YagiPattern())
    if antenna:
        out["antenna"] = antenna
    for key, value in scenario_rsu_extras(r).items():
        out[key] = value
    return out


def scenario_rsu_extras(r: RsuSpec) -> dict[str, Any]:
    """Keys of an RSU beyond the radio and the zone: its marker."""
    from rfbump.sim.scenario import MarkerSpec

    if r.marker is None:
        return {}
    return {
        "marker": {
            **_dataclass_diff(r.marker, MarkerSpec()),
            "distance_m": r.marker.distance_m,
        }
    }


def _flow(f: FlowSpec) -> dict[str, Any]:
    out: dict[str, Any] = {
        "share": f.share,
        "flow_vph": f.flow_vph,
        "min_headway_s": f.min_headway_s,
        "mix": Inline({c: w for c, w in f.mix}),
    }
    if f.entry_m is not None:
        out["entry_m"] = f.entry_m
    if f.speed_kmh is not None:
        out["speed_kmh"] = f.speed_kmh
    return out


def _lanes(offsets: tuple[float, ...]) -> dict[str, Any]:
    return {"lanes": len(offsets), "lane_offsets_m": list(offsets)}


def scenario_mapping(sc: Scenario) -> dict[str, Any]:
    """The TOML mapping of ``sc`` that :func:`~rfbump.sim.scenario.parse_scenario` reads back."""
    ch = sc.channel
    channel: dict[str, Any] = {"pathloss": ch.pathloss.model, "fading": ch.fading.model}
    from rfbump.radio.channel import ChannelParams
    from rfbump.radio.fading import FadingParams
    from rfbump.radio.pathloss import PathlossParams
    from rfbump.radio.per import FrameErrorModel

    channel.update(_dataclass_diff(ch.pathloss, PathlossParams(), skip=("model",)))
    channel.update(_dataclass_diff(ch.fading, FadingParams(), skip=("model",)))
    channel.update(_dataclass_diff(ch.frame, FrameErrorModel()))
    channel.update(_dataclass_diff(ch, ChannelParams(), skip=("pathloss", "fading", "frame")))
    channel["shadowing_db"] = ch.shadowing_db
    channel["decorrelation_m"] = ch.decorrelation_m
    channel["sensitivity_dbm"] = ch.frame.sensitivity_dbm
    road: dict[str, Any] = {"length_m": sc.road_length_m, "friction": sc.friction}
    if sc.lanes_forward_m:
        road["forward"] = _lanes(sc.lanes_forward_m)
    else:
        road["forward"] = {"lanes": 0, "lane_offsets_m": []}
    if sc.lanes_reverse_m:
        road["reverse"] = _lanes(sc.lanes_reverse_m)
    vehicles: dict[str, Any] = {}
    for name, cls in sc.classes.items():
        base = DEFAULT_CLASSES.get(name, VehicleClass(name))
        diff = _dataclass_diff(cls, base, skip=("name",))
        if diff or name not in DEFAULT_CLASSES:
            vehicles[name] = diff
    out: dict[str, Any] = {
        "name": sc.name,
        "description": sc.description,
        "seed": sc.seed,
        "dt_s": sc.dt_s,
        "max_time_s": sc.max_time_s,
        "limiter_tau_s": sc.limiter_tau_s,
        "release_speed_kmh": sc.release_speed_kmh,
        "road": road,
        "channel": channel,
        "traffic": {
            "vehicles": sc.vehicles,
            "forward": _flow(sc.forward),
            "reverse": _flow(sc.reverse),
        },
    }
    if sc.rsus:
        out["rsus"] = [_rsu(r) for r in sc.rsus]
    if vehicles:
        out["vehicles"] = vehicles
    idm = _dataclass_diff(sc.idm, type(sc.idm)())
    if idm:
        out["idm"] = idm
    if sc.ivu:
        out["ivu"] = dict(sc.ivu)
    from rfbump.sim.scenario import DEFAULT_SITE, GnssSpec

    out["positioning"] = sc.positioning
    if (sc.site_lat_deg, sc.site_lon_deg, sc.bearing_deg) != DEFAULT_SITE:
        out["site"] = {
            "lat_deg": sc.site_lat_deg,
            "lon_deg": sc.site_lon_deg,
            "bearing_deg": sc.bearing_deg,
        }
    gnss = _dataclass_diff(sc.gnss, GnssSpec())
    if "outages" in gnss:
        gnss["outages"] = [list(p) for p in sc.gnss.outages]
    if gnss:
        out["gnss"] = gnss
    if sc.odometer_scale_sd != 0.005:
        out["odometer_scale_sd"] = sc.odometer_scale_sd
    sumo = _cosim(sc.sumo)
    if sumo:
        out["sumo"] = sumo
    return out


def _hhmm(seconds: float) -> str:
    minutes = round(seconds / 60.0)
    return f"{minutes // 60:02d}:{minutes % 60:02d}"


def _vtype(c: cosim.VehicleClass) -> dict[str, Any]:
    """A SUMO vehicle type as its ``[sumo] classes`` table: name, share and what differs."""
    base = cosim.DEFAULT_CLASSES.get(c.name)
    out: dict[str, Any] = {"name": c.name, "share": c.share}
    if base is None:  # a type of one's own: every field (exempt only when it is)
        out.update({f.name: getattr(c, f.name) for f in fields(c) if f.name != "exempt"})
        if c.exempt:
            out["exempt"] = True
    else:
        out.update(_dataclass_diff(c, base, skip=("name", "share")))
    return out


def _cosim(spec: cosim.CosimSpec) -> dict[str, Any]:
    """The ``[sumo]`` table of ``spec``: the keys that differ from the defaults."""
    default = cosim.CosimSpec()
    out = _dataclass_diff(spec, default, skip=("bump", "schedule", "classes"))
    out.update(_dataclass_diff(spec.bump, default.bump))
    if spec.classes:
        out["classes"] = [_vtype(c) for c in spec.classes]
    if spec.schedule.start_clock_s != default.schedule.start_clock_s:
        out["start_clock"] = _hhmm(spec.schedule.start_clock_s)
    if spec.schedule.school_hours != default.schedule.school_hours:
        out["school_hours"] = [f"{_hhmm(a)}-{_hhmm(b)}" for a, b in spec.schedule.school_hours]
    return out


def scenario_toml(sc: Scenario, header: str = "") -> str:
    """``sc`` as TOML text (:func:`scenario_mapping` then :func:`dumps`)."""
    return dumps(scenario_mapping(sc), header=header)
