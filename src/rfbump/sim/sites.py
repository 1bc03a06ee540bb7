"""Sites nobody tuned on: whole RF-bump sites drawn from a distribution.

A *site spec* (``sites.toml``; the documented default ships as
:data:`DEFAULT_SPEC_PATH`) gives, for every property of a site, either a
fixed value, a range ``[low, high]`` (drawn uniformly; integers inclusive) or
a table of weights (a categorical draw). :func:`draw_site` turns a spec, a
seed and an index into a :class:`Site`: two ordinary scenarios of the same
road,

- ``surveyed``: the site as it was when it was commissioned (what a survey
  drive measures, :mod:`rfbump.sim.survey`), and
- ``today``: the same site after some drift: transmit power lost, the yagi's
  aim moved, rain on a road surveyed dry, part of the fixed shadowing
  changed, the traffic's own shadowing stronger or weaker.

The IVU only ever gets the survey; vehicles drive ``today``. Either scenario
can be written as TOML (:func:`rfbump.sim.toml_out.scenario_toml`) and rerun
on its own with ``rfbump simulate --scenario-file``. Site ``i`` of seed ``s``
is the same whatever the number of sites drawn (its generator is
``SeedSequence(s, spawn_key=(i,))``).

Geometry. Two carriageways, each with 1-3 lanes; forward lanes right of the
median (:math:`y < 0`), reverse lanes left. Each carriageway has 1-4 RSUs on
its right-hand verge, ``setback_m`` beyond its outer lane edge, poles
``spacing_m`` apart, the first ``approach_m`` from where its traffic enters;
each announces a zone ``zone_offset_m`` past its pole. The road ends
``tail_m`` after the last zone of either carriageway.
"""

from __future__ import annotations

import math
import pathlib
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from rfbump import paper
from rfbump.errors import ScenarioError
from rfbump.physics.vehicle import DEFAULT_CLASSES, SURFACE_FRICTION, VehicleClass
from rfbump.radio.antenna import YagiPattern
from rfbump.radio.channel import ChannelParams, Transmitter
from rfbump.radio.fading import FADING_MODELS, FadingParams
from rfbump.radio.pathloss import BLOCKAGE_CASES, PATHLOSS_MODELS, PathlossParams
from rfbump.sim.scenario import POSITIONING, FlowSpec, GnssSpec, MarkerSpec, RsuSpec, Scenario

DEFAULT_SPEC_PATH = pathlib.Path(__file__).with_name("sites.toml")

#: The limiter's release speed, the highest any vehicle of a drawn site wants [km/h].
RELEASE_KMH = paper.MAX_SPEED_KMH

#: Classes a site's traffic mixes (emergency vehicles are exempt from every zone).
MIX_CLASSES = ("car", "bus", "truck", "motorcycle", "emergency")


@dataclass(frozen=True)
class Uniform:
    """A uniform draw in [lo, hi] (a fixed value when lo == hi)."""

    lo: float
    hi: float
    integer: bool = False

    def draw(self, rng: np.random.Generator) -> float:
        if self.integer:
            return float(rng.integers(int(self.lo), int(self.hi) + 1))
        if self.lo == self.hi:
            return float(self.lo)
        return float(rng.uniform(self.lo, self.hi))


@dataclass(frozen=True)
class Choice:
    """A categorical draw: options and their weights (normalized)."""

    options: tuple[str, ...]
    weights: tuple[float, ...]

    def draw(self, rng: np.random.Generator) -> str:
        p = np.asarray(self.weights, dtype=np.float64)
        return self.options[int(rng.choice(len(p), p=p / p.sum()))]


# Every key of the spec: table -> key -> (kind, allowed bounds or choices, unit/meaning).
# kind: "float", "int", "share" (a probability), or "choice".
_FLOAT, _INT, _CHOICE = "float", "int", "choice"
SPEC_KEYS: dict[str, dict[str, tuple[str, Any, str]]] = {
    "road": {
        "approach_m": (_FLOAT, (300.0, 5000.0), "road before each carriageway's first pole [m]"),
        "tail_m": (_FLOAT, (200.0, 5000.0), "road after the last zone [m]"),
        "lanes": (_INT, (1, 3), "lanes per carriageway"),
        "lane_width_m": (_FLOAT, (2.5, 4.5), "lane width [m]"),
        "median_m": (_FLOAT, (0.0, 30.0), "gap between the carriageways [m]"),
        "surface": (_CHOICE, tuple(SURFACE_FRICTION), "surface when surveyed"),
    },
    "rsus": {
        "per_carriageway": (_INT, (1, 4), "RSUs on each carriageway"),
        "spacing_m": (_FLOAT, (100.0, 3000.0), "between poles of one carriageway [m]"),
        "setback_m": (_FLOAT, (0.5, 50.0), "pole beyond the outer lane's edge [m]"),
        "height_m": (_FLOAT, (0.5, 30.0), "antenna height [m]"),
        "gain_dbi": (_FLOAT, (0.0, 30.0), "yagi boresight gain [dBi]"),
        "beamwidth_deg": (_FLOAT, (5.0, 120.0), "yagi half-power beamwidth [deg]"),
        "front_to_back_db": (_FLOAT, (5.0, 40.0), "yagi front-to-back ratio [dB]"),
        "aim_error_deg": (_FLOAT, (0.0, 30.0), "|boresight error| at installation [deg]"),
        "tilt_deg": (_FLOAT, (-30.0, 10.0), "intended tilt [deg]"),
        "tilt_error_deg": (_FLOAT, (0.0, 15.0), "|tilt error| at installation [deg]"),
        "tx_power_dbm": (_FLOAT, (-10.0, 30.0), "transmit power [dBm]"),
        "zone_offset_m": (_FLOAT, (10.0, 500.0), "pole to zone start [m]"),
        "zone_length_m": (_FLOAT, (5.0, 100.0), "zone length [m]"),
        "zone_speed_kmh": (_FLOAT, (1.0, 12.0), "zone speed [km/h]"),
    },
    "channel": {
        "pathloss": (_CHOICE, PATHLOSS_MODELS, "path-loss model"),
        "exponent": (_FLOAT, (1.0, 6.0), "log_distance exponent"),
        "breakpoint_m": (_FLOAT, (10.0, 2000.0), "dual_slope breakpoint [m]"),
        "exponent_near": (_FLOAT, (1.0, 6.0), "dual_slope exponent before it"),
        "exponent_far": (_FLOAT, (1.0, 6.0), "dual_slope exponent after it"),
        "rel_permittivity": (_FLOAT, (1.0, 100.0), "two_ray ground permittivity"),
        "conductivity_spm": (_FLOAT, (0.0, 1.0), "two_ray ground conductivity [S/m]"),
        "blockage": (_CHOICE, BLOCKAGE_CASES, "3gpp_highway NLOSv case"),
        "shadowing_db": (_FLOAT, (0.0, 15.0), "total shadowing deviation [dB]"),
        "site_share": (_FLOAT, (0.0, 1.0), "share of its variance fixed to the site"),
        "decorrelation_m": (_FLOAT, (1.0, 500.0), "shadowing decorrelation distance [m]"),
        "fading": (_CHOICE, FADING_MODELS, "small-scale fading"),
        "k_factor_db": (_FLOAT, (-10.0, 30.0), "Rician K factor [dB]"),
        "nakagami_m": (_FLOAT, (0.5, 20.0), "Nakagami shape"),
        "beacon_rate_hz": (_FLOAT, (1.0, 10.0), "beacons per second"),
    },
    "traffic": {
        "speed_kmh": (_FLOAT, (20.0, 150.0), "the site's typical desired car speed [km/h]"),
        "speed_spread": (_FLOAT, (0.0, 0.5), "speed deviation as a share of the mean"),
        "car": (_FLOAT, (0.0, 1.0), "weight of cars in the mix"),
        "bus": (_FLOAT, (0.0, 1.0), "weight of buses"),
        "truck": (_FLOAT, (0.0, 1.0), "weight of trucks"),
        "motorcycle": (_FLOAT, (0.0, 1.0), "weight of motorcycles"),
        "emergency": (_FLOAT, (0.0, 1.0), "weight of emergency vehicles (exempt)"),
    },
    "marker": {
        "share": (_FLOAT, (0.0, 1.0), "probability that an RSU has a position marker"),
        "extra_m": (_FLOAT, (0.0, 500.0), "placed this much beyond what rfbump plan asks [m]"),
        "setback_m": (_FLOAT, (0.0, 30.0), "beyond the outer lane's edge [m]"),
        "height_m": (_FLOAT, (0.1, 10.0), "antenna height [m]"),
        "tx_power_dbm": (_FLOAT, (-40.0, 20.0), "transmit power [dBm]"),
        "gain_dbi": (_FLOAT, (-5.0, 20.0), "antenna gain [dBi]"),
        "beamwidth_deg": (_FLOAT, (10.0, 120.0), "half-power beamwidth, aimed across [deg]"),
        "rate_hz": (_FLOAT, (5.0, 500.0), "frames per second"),
        "shadowing_db": (_FLOAT, (0.0, 10.0), "its own shadowing [dB]"),
        "decorrelation_m": (_FLOAT, (0.5, 50.0), "its shadowing's decorrelation [m]"),
        "k_factor_db": (_FLOAT, (-10.0, 30.0), "its Rician K factor [dB]"),
    },
    "gnss": {
        "white_m": (_FLOAT, (0.0, 20.0), "white error per fix [m]"),
        "bias_m": (_FLOAT, (0.0, 20.0), "wandering bias [m]"),
        "bias_tau_s": (_FLOAT, (1.0, 1000.0), "its correlation time [s]"),
        "multipath_per_min": (_FLOAT, (0.0, 30.0), "multipath jumps a minute"),
        "multipath_m": (_FLOAT, (0.0, 100.0), "a jump's deviation [m]"),
        "multipath_s": (_FLOAT, (0.1, 60.0), "how long a jump lasts [s]"),
        "outage_share": (_FLOAT, (0.0, 1.0), "vehicles without a fix on the whole approach"),
        "outages": (_INT, (0, 5), "cuttings and bridges on each approach (no fix)"),
        "outage_m": (_FLOAT, (10.0, 2000.0), "the length of each [m]"),
    },
    "drift": {
        "tx_power_lost_db": (_FLOAT, (0.0, 20.0), "transmit power lost since the survey [dB]"),
        "aim_moved_deg": (_FLOAT, (0.0, 30.0), "|change of the yagi's aim| [deg]"),
        "rain": (_FLOAT, (0.0, 1.0), "probability that a dry-surveyed road is wet today"),
        "shadowing_changed": (_FLOAT, (0.0, 1.0), "share of the fixed shadowing redrawn"),
        "shadowing_scale": (_FLOAT, (0.1, 5.0), "today's traffic shadowing over the survey's"),
    },
    "fleet": {
        "receiver_sd_db": (_FLOAT, (0.0, 10.0), "spread of the receivers' own RSSI offsets [dB]"),
        "odometer_scale_sd": (_FLOAT, (0.0, 0.1), "spread of the odometers' scale errors [-]"),
    },
}


@dataclass(frozen=True)
class SiteSpec:
    """A validated site distribution: table -> key -> :class:`Uniform` or :class:`Choice`."""

    name: str
    draws: Mapping[str, Mapping[str, Uniform | Choice]]
    source: str = "<sites>"
    positioning: str = "rssi"

    def get(self, table: str, key: str) -> Uniform | Choice:
        return self.draws[table][key]


def _fail(source: str, key: str, message: str) -> ScenarioError:
    return ScenarioError(message, file=source, key=key)


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _parse_entry(v: Any, kind: str, allowed: Any, source: str, where: str) -> Uniform | Choice:
    if kind == _CHOICE:
        if isinstance(v, str):
            v = {v: 1.0}
        if not isinstance(v, Mapping) or not v:
            raise _fail(source, where, "expected a name or a table of weights {name = weight}")
        opts, weights = [], []
        for name, w in v.items():
            if name not in allowed:
                raise _fail(source, f"{where}.{name}", f"unknown; allowed: {', '.join(allowed)}")
            if not _number(w) or w < 0:
                raise _fail(source, f"{where}.{name}", f"expected a weight >= 0, got {w!r}")
            opts.append(str(name))
            weights.append(float(w))
        if sum(weights) <= 0:
            raise _fail(source, where, "the weights must add up to more than 0")
        return Choice(tuple(opts), tuple(weights))
    lo_ok, hi_ok = allowed
    if _number(v):
        lo = hi = float(v)
    elif isinstance(v, list) and len(v) == 2 and all(_number(x) for x in v):
        lo, hi = float(v[0]), float(v[1])
    else:
        raise _fail(source, where, f"expected a number or [low, high], got {v!r}")
    if not (lo <= hi):
        raise _fail(source, where, f"low {lo:g} is above high {hi:g}")
    if lo < lo_ok or hi > hi_ok:
        raise _fail(
            source, where, f"[{lo:g}, {hi:g}] is out of range: allowed [{lo_ok:g}, {hi_ok:g}]"
        )
    if kind == _INT and (lo != int(lo) or hi != int(hi)):
        raise _fail(source, where, f"expected whole numbers, got {v!r}")
    return Uniform(lo, hi, integer=kind == _INT)


def parse_site_spec(data: Mapping[str, Any], source: str = "<sites>") -> SiteSpec:
    """Validate a parsed ``sites.toml`` into a :class:`SiteSpec`.

    Missing keys take the shipped default's value, so a spec file may give
    only what it changes. Unknown tables or keys, values out of the allowed
    bounds (:data:`SPEC_KEYS`) and bad types are a
    :class:`~rfbump.errors.ScenarioError` naming the file and the key.
    """
    default = _default_data() if source != str(DEFAULT_SPEC_PATH) else {}
    allowed_top = {"name", "description", "positioning", *SPEC_KEYS}
    for k in data:
        if k not in allowed_top:
            raise _fail(source, k, f"unknown key; allowed: {', '.join(sorted(allowed_top))}")
    name = data.get("name", default.get("name", "sites"))
    if not isinstance(name, str):
        raise _fail(source, "name", f"expected a string, got {name!r}")
    positioning = data.get("positioning", default.get("positioning", "rssi"))
    if positioning not in POSITIONING:
        raise _fail(source, "positioning", f"{positioning!r}; allowed: {', '.join(POSITIONING)}")
    draws: dict[str, dict[str, Uniform | Choice]] = {}
    for table, keys in SPEC_KEYS.items():
        given = data.get(table, {})
        if not isinstance(given, Mapping):
            raise _fail(source, table, "expected a table")
        for k in given:
            if k not in keys:
                raise _fail(
                    source, f"{table}.{k}", f"unknown key; allowed: {', '.join(sorted(keys))}"
                )
        base = default.get(table, {})
        draws[table] = {}
        for k, (kind, allowed, _doc) in keys.items():
            if k in given:
                v = given[k]
            elif k in base:
                v = base[k]
            else:
                raise _fail(source, f"{table}.{k}", "missing (and no default)")
            draws[table][k] = _parse_entry(v, kind, allowed, source, f"{table}.{k}")
    mix = 0.0
    for c in MIX_CLASSES:
        d = draws["traffic"][c]
        mix += d.hi if isinstance(d, Uniform) else 0.0
    if mix <= 0:
        raise _fail(source, "traffic", "the class weights must allow some traffic")
    return SiteSpec(name=name, draws=draws, source=source, positioning=str(positioning))


def with_positioning(spec: SiteSpec, mode: str | None) -> SiteSpec:
    """The spec with its sites' positioning set to ``mode`` (None: as the spec says)."""
    if mode is None:
        return spec
    if mode not in POSITIONING:
        raise ScenarioError(f"{mode!r}; allowed: {', '.join(POSITIONING)}", key="positioning")
    return replace(spec, positioning=mode)


def _default_data() -> dict[str, Any]:
    return tomllib.loads(DEFAULT_SPEC_PATH.read_text(encoding="utf-8"))


def load_site_spec(path: str | pathlib.Path | None = None) -> SiteSpec:
    """Read a site spec (the shipped default when ``path`` is None)."""
    p = DEFAULT_SPEC_PATH if path is None else pathlib.Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except IsADirectoryError as exc:
        raise ScenarioError("is a directory, expected a sites TOML file", file=str(p)) from exc
    except OSError as exc:
        raise ScenarioError(f"cannot read: {exc.strerror}", file=str(p)) from exc
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"not UTF-8 text: {exc.reason}", file=str(p)) from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"not valid TOML: {exc}", file=str(p)) from exc
    return parse_site_spec(data, source=str(p))


@dataclass(frozen=True)
class Site:
    """One drawn site: the surveyed and today's scenario, and what drifted between them."""

    index: int
    seed: int
    surveyed: Scenario
    today: Scenario
    drift: Mapping[str, float] = field(default_factory=dict)
    traits: Mapping[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.today.name


def _g(spec: SiteSpec, rng: np.random.Generator, table: str, key: str) -> Any:
    return spec.get(table, key).draw(rng)


#: The marker's and the receivers' fields drawn as they are, in the order drawn.
MARKER_DRAWN = ("height_m", "tx_power_dbm", "gain_dbi", "beamwidth_deg", "rate_hz",
                "shadowing_db", "decorrelation_m", "k_factor_db")  # fmt: skip
GNSS_DRAWN = ("white_m", "bias_m", "bias_tau_s", "multipath_per_min", "multipath_m",
              "multipath_s", "outage_share")  # fmt: skip


def _drawn(
    spec: SiteSpec, rng: np.random.Generator, table: str, keys: tuple[str, ...]
) -> dict[str, Any]:
    """One draw of each of ``keys`` from the spec's ``table``, in order."""
    return {k: float(_g(spec, rng, table, k)) for k in keys}


def _lane_offsets(lanes: int, width: float, median: float, sign: float) -> tuple[float, ...]:
    return tuple(sign * (median / 2.0 + width * (i + 0.5)) for i in range(lanes))


def _classes(
    spec: SiteSpec, rng: np.random.Generator
) -> tuple[dict[str, VehicleClass], tuple[tuple[str, float], ...]]:
    """The site's class speeds (scaled to its typical speed) and its mix."""
    v = float(_g(spec, rng, "traffic", "speed_kmh"))
    spread = float(_g(spec, rng, "traffic", "speed_spread"))
    classes = dict(DEFAULT_CLASSES)
    # Heavy vehicles keep their own, lower ceilings (a truck does not do 130 km/h),
    # and nobody's desired speed passes the limiter's release speed (paper: 120 km/h).
    for name in ("car", "bus", "truck", "motorcycle", "emergency"):
        base = DEFAULT_CLASSES[name]
        share = base.speed_mean_kmh / DEFAULT_CLASSES["car"].speed_mean_kmh
        ceiling = min(base.speed_max_kmh + 10.0, RELEASE_KMH)
        mean = max(min(v * share, ceiling), 15.0)
        vmax = min(max(mean * (1 + 2 * spread), mean), RELEASE_KMH)
        vmin = max(mean * (1 - 2 * spread), 10.0)
        classes[name] = replace(
            base,
            speed_mean_kmh=mean,
            speed_std_kmh=mean * spread,
            speed_min_kmh=min(vmin, mean),
            speed_max_kmh=vmax,
        )
    weights = [(c, float(_g(spec, rng, "traffic", c))) for c in MIX_CLASSES]
    if sum(w for c, w in weights if c != "emergency") <= 0:
        weights = [("car", 1.0), *[(c, w) for c, w in weights if c == "emergency"]]
    total = sum(w for _, w in weights)
    mix = tuple((c, w / total) for c, w in weights if w > 0)
    return classes, mix


def _channel(spec: SiteSpec, rng: np.random.Generator, site_seed: int) -> ChannelParams:
    model = str(_g(spec, rng, "channel", "pathloss"))
    near = float(_g(spec, rng, "channel", "exponent_near"))
    far = max(float(_g(spec, rng, "channel", "exponent_far")), near)
    pl = PathlossParams(
        model=model,
        exponent=float(_g(spec, rng, "channel", "exponent")),
        breakpoint_m=float(_g(spec, rng, "channel", "breakpoint_m")),
        exponent_near=near,
        exponent_far=far,
        rel_permittivity=float(_g(spec, rng, "channel", "rel_permittivity")),
        conductivity_spm=float(_g(spec, rng, "channel", "conductivity_spm")),
        blockage=str(_g(spec, rng, "channel", "blockage")),
    )
    fading = FadingParams(
        model=str(_g(spec, rng, "channel", "fading")),
        k_factor_db=float(_g(spec, rng, "channel", "k_factor_db")),
        nakagami_m=float(_g(spec, rng, "channel", "nakagami_m")),
    )
    sigma = float(_g(spec, rng, "channel", "shadowing_db"))
    share = float(_g(spec, rng, "channel", "site_share"))
    return ChannelParams(
        pathloss=pl,
        fading=fading,
        shadowing_db=sigma * math.sqrt(1.0 - share),
        site_shadowing_db=sigma * math.sqrt(share),
        site_seed=site_seed,
        decorrelation_m=float(_g(spec, rng, "channel", "decorrelation_m")),
        beacon_rate_hz=float(_g(spec, rng, "channel", "beacon_rate_hz")),
    )


def _rsus(
    spec: SiteSpec,
    rng: np.random.Generator,
    cw: int,
    lanes: tuple[float, ...],
    width: float,
) -> list[dict[str, Any]]:
    """One carriageway's RSUs, pole positions relative to its first pole (along travel)."""
    k = int(_g(spec, rng, "rsus", "per_carriageway"))
    out: list[dict[str, Any]] = []
    along = 0.0
    for i in range(k):
        offset = float(_g(spec, rng, "rsus", "zone_offset_m"))
        length = float(_g(spec, rng, "rsus", "zone_length_m"))
        if i > 0:
            gap = float(_g(spec, rng, "rsus", "spacing_m"))
            prev = out[-1]
            # The next pole stands past the previous zone (and 20 m more).
            along += max(gap, prev["zone_offset_m"] + prev["zone_length_m"] + 20.0)
        outer = max(abs(y) for y in lanes) + width / 2.0
        aim = float(_g(spec, rng, "rsus", "aim_error_deg")) * float(rng.choice((-1.0, 1.0)))
        tilt = float(_g(spec, rng, "rsus", "tilt_deg")) + float(
            _g(spec, rng, "rsus", "tilt_error_deg")
        ) * float(rng.choice((-1.0, 1.0)))
        out.append(
            {
                "along_m": along,
                "lateral_m": outer + float(_g(spec, rng, "rsus", "setback_m")),
                "height_m": float(_g(spec, rng, "rsus", "height_m")),
                "antenna": YagiPattern(
                    gain_dbi=float(_g(spec, rng, "rsus", "gain_dbi")),
                    beamwidth_deg=float(_g(spec, rng, "rsus", "beamwidth_deg")),
                    front_to_back_db=float(_g(spec, rng, "rsus", "front_to_back_db")),
                ),
                "aim_error_deg": aim,
                "tilt_deg": max(min(tilt, 10.0), -30.0),
                "tx_power_dbm": float(_g(spec, rng, "rsus", "tx_power_dbm")),
                "zone_offset_m": offset,
                "zone_length_m": length,
                "zone_speed_kmh": float(_g(spec, rng, "rsus", "zone_speed_kmh")),
                "carriageway": cw,
            }
        )
    return out


def draw_site(spec: SiteSpec, seed: int, index: int) -> Site:
    """Site ``index`` of the sites drawn with ``seed`` (see the module docstring)."""
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(int(index),)))
    site_seed = int(rng.integers(0, 2**62))
    run_seed = int(rng.integers(0, 2**62))
    lanes_n = int(_g(spec, rng, "road", "lanes"))
    width = float(_g(spec, rng, "road", "lane_width_m"))
    median = float(_g(spec, rng, "road", "median_m"))
    surface = str(_g(spec, rng, "road", "surface"))
    fwd_lanes = _lane_offsets(lanes_n, width, median, -1.0)
    rev_lanes = _lane_offsets(lanes_n, width, median, 1.0)
    channel = _channel(spec, rng, site_seed)
    classes, mix = _classes(spec, rng)
    groups = {
        1: _rsus(spec, rng, 1, fwd_lanes, width),
        -1: _rsus(spec, rng, -1, rev_lanes, width),
    }
    approach = {cw: float(_g(spec, rng, "road", "approach_m")) for cw in (1, -1)}
    tail = float(_g(spec, rng, "road", "tail_m"))
    span = {
        cw: g[-1]["along_m"] + g[-1]["zone_offset_m"] + g[-1]["zone_length_m"]
        for cw, g in groups.items()
    }
    length = max(approach[cw] + span[cw] for cw in (1, -1)) + tail
    rsus: list[RsuSpec] = []
    for cw, group in groups.items():
        for j, r in enumerate(group):
            x = approach[cw] + r["along_m"] if cw > 0 else length - approach[cw] - r["along_m"]
            tx = Transmitter(
                x_m=x,
                y_m=-cw * r["lateral_m"],
                height_m=r["height_m"],
                boresight_deg=(180.0 if cw > 0 else 0.0) + r["aim_error_deg"],
                tilt_deg=r["tilt_deg"],
                tx_power_dbm=r["tx_power_dbm"],
                tx_loss_db=0.0,
                antenna=r["antenna"],
            )
            rsus.append(
                RsuSpec(
                    rsu_id=(1 if cw > 0 else 101) + j,
                    carriageway=cw,
                    tx=tx,
                    zone_speed_kmh=r["zone_speed_kmh"],
                    zone_length_m=r["zone_length_m"],
                    zone_offset_m=r["zone_offset_m"],
                )
            )
    v_min = min(c.speed_min_kmh for n, c in classes.items() if any(m == n for m, _ in mix))
    max_time = length / (v_min / 3.6) + 600.0
    flow = FlowSpec(share=0.5, flow_vph=600.0, min_headway_s=1.0, mix=mix)
    name = f"site-{int(seed)}-{int(index):04d}"
    surveyed = Scenario(
        name=name,
        description=f"drawn site {index} of seed {seed} ({spec.name}), as surveyed",
        seed=run_seed,
        dt_s=0.1,
        max_time_s=float(min(max_time, 1e6)),
        road_length_m=length,
        friction=SURFACE_FRICTION[surface],
        lanes_forward_m=fwd_lanes,
        lanes_reverse_m=rev_lanes,
        rsus=tuple(rsus),
        channel=channel,
        vehicles=1,
        forward=flow,
        reverse=flow,
        classes=classes,
    )
    today, drift = _drift(spec, rng, surveyed, surface)
    # Drawn last, so that adding them left every site drawn before the same.
    extras = _equipment(spec, rng, surveyed, classes, fwd_lanes, rev_lanes, width)
    surveyed = replace(surveyed, **extras)
    today = replace(
        today,
        **{
            **extras,
            "rsus": _with_markers(today.rsus, extras["rsus"]),
            "channel": replace(today.channel, receiver_sd_db=extras["channel"].receiver_sd_db),
        },
    )
    traits = {
        "surface": surface,
        "pathloss": channel.pathloss.model,
        "fading": channel.fading.model,
        "rsus_forward": len(groups[1]),
        "rsus_reverse": len(groups[-1]),
        "lanes": lanes_n,
    }
    return Site(
        index=int(index),
        seed=int(seed),
        surveyed=surveyed,
        today=replace(today, description=f"drawn site {index} of seed {seed} ({spec.name}), today"),
        drift=drift,
        traits=traits,
    )


def _drift(
    spec: SiteSpec, rng: np.random.Generator, sc: Scenario, surface: str
) -> tuple[Scenario, dict[str, float]]:
    """Today's state of a surveyed site, and how much each property drifted."""
    lost = float(_g(spec, rng, "drift", "tx_power_lost_db"))
    rsus = []
    moved_max = 0.0
    for r in sc.rsus:
        moved = float(_g(spec, rng, "drift", "aim_moved_deg")) * float(rng.choice((-1.0, 1.0)))
        moved_max = max(moved_max, abs(moved))
        tx = replace(
            r.tx,
            tx_power_dbm=max(r.tx.tx_power_dbm - lost, -30.0),
            boresight_deg=r.tx.boresight_deg + moved,
        )
        rsus.append(replace(r, tx=tx))
    rain = bool(rng.random() < float(_g(spec, rng, "drift", "rain")))
    friction = sc.friction
    if rain and surface != "wet":
        friction = min(friction, SURFACE_FRICTION["wet"])
    changed = float(_g(spec, rng, "drift", "shadowing_changed"))
    scale = float(_g(spec, rng, "drift", "shadowing_scale"))
    ch = sc.channel
    channel = replace(
        ch,
        site_changed=changed if ch.site_shadowing_db > 0 else 0.0,
        shadowing_db=min(ch.shadowing_db * scale, 20.0),
    )
    today = replace(sc, rsus=tuple(rsus), friction=friction, channel=channel)
    drift = {
        "tx_power_lost_db": lost,
        "aim_moved_deg": moved_max,
        "rain": 1.0 if (rain and surface != "wet") else 0.0,
        "shadowing_changed": channel.site_changed,
        "shadowing_scale": scale,
    }
    return today, drift


def _equipment(
    spec: SiteSpec,
    rng: np.random.Generator,
    sc: Scenario,
    classes: Mapping[str, VehicleClass],
    fwd: tuple[float, ...],
    rev: tuple[float, ...],
    width: float,
) -> dict[str, Any]:
    """The site's markers, the fleet's receivers and GNSS, and the positioning mode.

    A marker stands where ``rfbump plan`` asks for the fastest class's top
    speed (:func:`rfbump.planner.plan_marker`), and ``extra_m`` more.
    """
    from rfbump.planner import plan_marker

    top = max(c.speed_max_kmh for c in classes.values() if not c.exempt) / 3.6
    rsus = []
    for r in sc.rsus:
        lanes = fwd if r.carriageway > 0 else rev
        outer = max(abs(y) for y in lanes) + width / 2.0
        has = bool(rng.random() < float(_g(spec, rng, "marker", "share")))
        vz = min(r.zone_speed_kmh, top * 3.6) / 3.6
        need = plan_marker(top, zone_speed_mps=vz).marker_before_zone_m
        m = MarkerSpec(
            distance_m=need + float(_g(spec, rng, "marker", "extra_m")),
            lateral_m=outer + float(_g(spec, rng, "marker", "setback_m")),
            **_drawn(spec, rng, "marker", MARKER_DRAWN),
        )
        rsus.append(replace(r, marker=m if has else None))
    n_out = int(_g(spec, rng, "gnss", "outages"))
    outages = []
    for _ in range(n_out):
        length = float(_g(spec, rng, "gnss", "outage_m"))
        start = float(rng.uniform(0.0, max(sc.road_length_m - length, 1.0)))
        outages.append((start, start + length))
    gnss = GnssSpec(**_drawn(spec, rng, "gnss", GNSS_DRAWN), outages=tuple(sorted(outages)))
    channel = replace(sc.channel, receiver_sd_db=float(_g(spec, rng, "fleet", "receiver_sd_db")))
    return {
        "rsus": tuple(rsus),
        "gnss": gnss,
        "positioning": spec.positioning,
        "channel": channel,
        "odometer_scale_sd": float(_g(spec, rng, "fleet", "odometer_scale_sd")),
    }


def _with_markers(today: tuple[RsuSpec, ...], surveyed: tuple[RsuSpec, ...]) -> tuple[RsuSpec, ...]:
    """Today's RSUs (their drift kept) with the markers drawn for the surveyed ones."""
    return tuple(replace(t, marker=s.marker) for t, s in zip(today, surveyed, strict=True))


def draw_sites(spec: SiteSpec, n: int, seed: int, first: int = 0) -> list[Site]:
    """Sites ``first .. first + n - 1`` of ``seed``."""
    if not (0 <= n <= 100_000):
        raise ScenarioError(f"{n} sites is out of range: allowed [0, 100000]", key="sites")
    return [draw_site(spec, seed, i) for i in range(first, first + n)]
