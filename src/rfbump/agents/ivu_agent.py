"""The in-vehicle unit's agent: radio, GNSS and vehicle bus -> controller ``step`` -> limiter.

Kept as one file (over 800 lines): the tick below, from radio to limiter, acts on one
state in one order; its steps read top to bottom as the list says.

``rfbump ivu run --config ivu.toml`` runs :class:`IvuAgent`; ``docs/guide/agents.md``
is the user's guide. Every tick (``tick_s``, 0.1 s) it

1. drains the radio. Every frame goes through the verifier
   (:meth:`rfbump.protocol.Verifier.process`, with the receiver's own GNSS
   position when it has a usable fix, so that a beacon naming a zone far
   from the vehicle, relayed or replayed from another site, is refused).
   Each result type has its place: a certificate fills the verifier's
   cache, a revocation is applied and logged, a geometry frame is kept by
   the verifier for its RSU's compact beacons (which it pairs as the
   protocol module says), a marker frame goes to the marker pass detector
   (:func:`rfbump.ivu.marker.frame`, at the odometer of its arrival; one
   follower per transmitter, a group's lead told by its distance; in the
   compact profile also one that no beacon announced, whose pass then places
   the zone it names, :func:`rfbump.ivu.fixes._unannounced`), and
   a beacon becomes one of the tick's frames for the controller
   (:class:`rfbump.ivu.controller.Frames`: its RSSI and payload, with the
   zone's geometry). Anything that fails is counted by reason and dropped,
   never raised: junk, floods and forgeries must not stop the agent. A
   beacon with ``enabled = false`` or ``test_mode`` is counted, not used;
2. reads the vehicle's speed, odometer and heading
   (:mod:`rfbump.backends.vehicle_bus`) and, if configured, the latest GNSS
   fix (:func:`rfbump.backends.gnss.open_gnss`; a missing or unusable fix
   counts as no GNSS), asks the marker detector for a confirmed pass
   (:func:`rfbump.ivu.marker.tick`) and runs the same
   :func:`rfbump.ivu.controller.step` as the simulator;
3. logs every change of mode (``transition``), the alarm when GNSS and the
   radio disagree (``alarm`` / ``alarm_cleared``; also in ``status.json``),
   each marker pass, and sends the limit to the limiter backend (the CAN
   frames of ``rfbump_ivu.dbc``, or the ``sim`` model);
4. saves the controller's and the marker detector's state (atomically), so
   that a restarted agent carries on where it was.

The controller's time and odometer are those of the vehicle reading (its
message's arrival), as the simulator gives its controller the state at the
tick; frames between two readings are placed by the last reading's
odometer and speed. A missing vehicle reading holds the last one for
``vehicle_timeout_s``; then the agent commands no new restriction and lets
any limit go at ``restart_ramp_mps2``. After a restart whose saved state
cannot be used (too old, another controller version or site table), the
limit last commanded rises no faster than that either.

The config file (every key, with its default)::

    [ivu]
    trust_roots = ["root.pub.pem"]   # road authority public keys (PEM)
    tick_s = 0.1
    secured = true                   # act only on verified (signed) beacons
    allow_compact = false            # accept unsigned compact beacons (closed test sites)
    survey = ""                      # site table: a survey file (`rfbump survey`);
                                     # "" = the generic model for every RSU
    state_dir = "ivu-state"          # controller state across restarts
    state_max_age_s = 10.0           # older saved state is not restored
    status_interval_s = 1.0
    log = "-"
    exempt = false                   # an emergency vehicle: never limited
    vehicle_timeout_s = 1.0
    restart_ramp_mps2 = 2.0          # the limit's rise without a usable state [m/s^2]
    road_start = false               # no RSU stands behind where the agent starts
                                     # (a test track, the HIL rig's road)
    max_future_ms = 40               # verifier tolerances
    max_age_ms = 2000
    max_zone_distance_m = 6000.0     # beacons naming a position farther from the
                                     # vehicle's GNSS fix are refused
    max_geometry_age_ms = 3000       # a geometry frame holds this long for compact beacons

    [radio]
    backend = "udp"                  # other keys go to the backend
    port = 47475

    [vehicle]
    source = "can"                   # or "fixed" (speed_kmh = ...); other keys go to it

    [limiter]
    backend = "sim"                  # or "can" (rfbump.ivu.limiter); other keys go to it:
                                     # can: interface, channel, port, hop_limit, bitrate, ...

    [gnss]                           # optional; absent or backend = "none": no GNSS
    backend = "gpsd"                 # gpsd (host, port, device), nmea (port, baudrate),
                                     # fixed (lat_deg, lon_deg); and the usability rules:
                                     # max_hdop, max_sigma_m, max_age_s, min_course_speed_mps

    [controller]                     # any scalar field of IvuParams (plan_decel_mps2, ...)
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import pathlib
import pickle
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rfbump import protocol as p
from rfbump.agents.common import (
    JsonLog,
    StopFlag,
    jsonable,
    load_toml,
    no_leftovers,
    resolve,
    section,
    take,
)
from rfbump.backends.gnss import GnssFix, GnssSource, gnss_class
from rfbump.backends.radio import RadioBus, RadioMessage, open_radio
from rfbump.backends.vehicle_bus import VehicleReading, VehicleSource, open_vehicle
from rfbump.errors import (
    AgentError,
    BackendError,
    ConfigError,
    FrameError,
    GnssError,
    ParameterError,
    RadioError,
    RfBumpError,
    UnannouncedMarkerError,
    VerificationError,
)
from rfbump.ivu import controller as ctl
from rfbump.ivu import marker as mk
from rfbump.ivu import slots as lay
from rfbump.ivu.limiter import SpeedLimiter, open_limiter
from rfbump.ivu.sitetable import SiteTables, from_survey, generic_only
from rfbump.units import mps_to_kmh

#: GNSS backends a config file may name (``replay`` takes fix objects: code only).
GNSS_FROM_CONFIG = ("gpsd", "nmea", "fixed")
#: A fix whose receiver time lies within this of its arrival on the agent's clock is
#: placed at the receiver's time (the epoch), else at its arrival [s].
GNSS_CLOCK_AGREEMENT_S = 1.0
#: How often a GNSS source that could not be opened is tried again [s].
GNSS_RETRY_S = 5.0
#: One log line per rejection reason per this long [s].
REJECT_LOG_S = 5.0

_NAN = math.nan


@dataclass(frozen=True)
class IvuConfig:
    """The IVU agent's configuration (module docstring lists every key)."""

    trust_roots: tuple[pathlib.Path, ...]
    state_dir: pathlib.Path
    tick_s: float = 0.1
    secured: bool = True
    allow_compact: bool = False
    survey: pathlib.Path | None = None
    state_max_age_s: float = 10.0
    status_interval_s: float = 1.0
    log: str = "-"
    exempt: bool = False
    vehicle_timeout_s: float = 1.0
    restart_ramp_mps2: float = 2.0
    road_start: bool = False
    max_future_ms: int = 40
    max_age_ms: int = 2000
    max_zone_distance_m: float = p.DEFAULT_MAX_ZONE_DISTANCE_M
    max_geometry_age_ms: int = 3000
    radio_backend: str = "udp"
    radio_options: dict[str, Any] = field(default_factory=dict)
    vehicle_source: str = "can"
    vehicle_options: dict[str, Any] = field(default_factory=dict)
    limiter_backend: str = "sim"
    limiter_options: dict[str, Any] = field(default_factory=dict)
    gnss_backend: str | None = None
    gnss_options: dict[str, Any] = field(default_factory=dict)
    controller: dict[str, Any] = field(default_factory=dict)
    source_file: str = "<config>"

    def __post_init__(self) -> None:
        checks = [
            ("ivu.tick_s", 0.01 <= self.tick_s <= 1.0, "[0.01, 1]"),
            ("ivu.state_max_age_s", 0 <= self.state_max_age_s <= 3600, "[0, 3600]"),
            ("ivu.status_interval_s", 0.05 <= self.status_interval_s <= 3600, "[0.05, 3600]"),
            ("ivu.vehicle_timeout_s", 0.05 <= self.vehicle_timeout_s <= 60, "[0.05, 60]"),
            ("ivu.restart_ramp_mps2", 0.1 <= self.restart_ramp_mps2 <= 20, "[0.1, 20]"),
            ("ivu.max_future_ms", 0 <= self.max_future_ms <= 60_000, "[0, 60000]"),
            ("ivu.max_age_ms", 0 <= self.max_age_ms <= 3_600_000, "[0, 3600000]"),
            (
                "ivu.max_zone_distance_m",
                0 < self.max_zone_distance_m <= 20_000_000,
                "(0, 2e7]",
            ),
            ("ivu.max_geometry_age_ms", 0 <= self.max_geometry_age_ms <= 60_000, "[0, 60000]"),
        ]
        for name, ok, allowed in checks:
            if not ok:
                raise ConfigError(
                    f"{getattr(self, name.split('.', 1)[1])!r} is out of range: allowed {allowed}",
                    file=self.source_file,
                    key=name,
                )
        if self.secured and not self.trust_roots:
            raise ConfigError(
                "secured = true needs at least one trust root",
                file=self.source_file,
                key="ivu.trust_roots",
            )
        if self.gnss_backend is not None and self.gnss_backend not in GNSS_FROM_CONFIG:
            raise ConfigError(
                f"unknown GNSS backend {self.gnss_backend!r}; allowed: none, "
                + ", ".join(GNSS_FROM_CONFIG),
                file=self.source_file,
                key="gnss.backend",
            )

    def site_tables(self) -> SiteTables:
        """The site table: from the survey file named by ``survey``, else the generic model."""
        if self.survey is None:
            return generic_only()
        from rfbump.sim.survey import load_survey

        try:
            return from_survey(load_survey(self.survey))
        except (ConfigError, ParameterError) as exc:
            raise ConfigError(str(exc), file=self.source_file, key="ivu.survey") from exc

    def controller_params(self, tables: SiteTables | None = None) -> ctl.IvuParams:
        """The controller's parameters: defaults, ``[controller]``, ``secured``, the site table."""
        overrides = dict(self.controller)
        overrides.setdefault("secured", self.secured)
        known = {f.name for f in dataclasses.fields(ctl.IvuParams)} - {"tables"}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ConfigError(
                f"unknown key(s) {unknown}; allowed: {', '.join(sorted(known))}",
                file=self.source_file,
                key="controller",
            )
        try:
            return ctl.IvuParams(
                **overrides, tables=tables if tables is not None else self.site_tables()
            )
        except ParameterError as exc:
            raise ConfigError(
                f"{exc.value!r} is out of range: allowed {exc.allowed}",
                file=self.source_file,
                key=f"controller.{exc.name}",
            ) from exc
        except TypeError as exc:
            raise ConfigError(str(exc), file=self.source_file, key="controller") from exc

    def open_gnss(self, clock: Callable[[], float] | None = None) -> GnssSource | None:
        """The configured GNSS source, built but not yet opened (``None``: no GNSS).

        Its options are checked here (a bad one is a :class:`ConfigError`
        naming ``gnss.<option>``); connecting is the agent's job, which goes
        on without GNSS and tries again when the receiver or gpsd is not up.
        """
        if self.gnss_backend is None:
            return None
        opts = dict(self.gnss_options)
        if clock is not None:
            opts["clock"] = clock
        try:
            cls = gnss_class(self.gnss_backend)
            return cls(**opts)
        except ParameterError as exc:
            key = exc.name if exc.name.startswith("gnss.") else f"gnss.{exc.name}"
            raise ConfigError(
                f"{exc.value!r} is out of range: allowed {exc.allowed}",
                file=self.source_file,
                key=key,
            ) from exc
        except TypeError as exc:
            raise ConfigError(f"bad option: {exc}", file=self.source_file, key="gnss") from exc
        except BackendError as exc:
            raise ConfigError(str(exc), file=self.source_file, key="gnss.backend") from exc

    @classmethod
    def from_file(cls, path: str | os.PathLike[str]) -> IvuConfig:
        """Parse ``ivu.toml``; :class:`ConfigError` naming the file and key on any problem."""
        path = pathlib.Path(path)
        file = str(path)
        data = load_toml(path)
        base = path.parent
        tables = ("ivu", "radio", "vehicle", "limiter", "gnss", "controller")
        parts = {name: section(data, name, file=file) for name in tables}
        no_leftovers(
            {k: v for k, v in data.items() if k not in tables}, file=file, where="(top level)"
        )
        ivu = parts["ivu"]

        def t(key: str, default: Any, kind: Any) -> Any:
            return take(ivu, key, default, kind, file=file, where="ivu")

        roots = t("trust_roots", [], list)
        if not all(isinstance(r, str) for r in roots):
            raise ConfigError("expected a list of file names", file=file, key="ivu.trust_roots")
        survey = t("survey", "", str)
        kwargs: dict[str, Any] = dict(
            trust_roots=tuple(resolve(base, r) for r in roots),
            state_dir=resolve(base, t("state_dir", "ivu-state", str)),
            tick_s=t("tick_s", 0.1, float),
            secured=t("secured", True, bool),
            allow_compact=t("allow_compact", False, bool),
            survey=resolve(base, survey) if survey else None,
            state_max_age_s=t("state_max_age_s", 10.0, float),
            status_interval_s=t("status_interval_s", 1.0, float),
            log=t("log", "-", str),
            exempt=t("exempt", False, bool),
            vehicle_timeout_s=t("vehicle_timeout_s", 1.0, float),
            restart_ramp_mps2=t("restart_ramp_mps2", 2.0, float),
            road_start=t("road_start", False, bool),
            max_future_ms=t("max_future_ms", 40, int),
            max_age_ms=t("max_age_ms", 2000, int),
            max_zone_distance_m=t("max_zone_distance_m", p.DEFAULT_MAX_ZONE_DISTANCE_M, float),
            max_geometry_age_ms=t("max_geometry_age_ms", 3000, int),
        )
        no_leftovers(ivu, file=file, where="ivu")
        if kwargs["log"] not in ("-", "stderr"):
            kwargs["log"] = str(resolve(base, kwargs["log"]))
        for name, key, default in (
            ("radio", "backend", "udp"),
            ("vehicle", "source", "can"),
            ("limiter", "backend", "sim"),
        ):
            table = parts[name]
            kwargs[f"{name}_{key}"] = take(table, key, default, str, file=file, where=name)
            kwargs[f"{name}_options"] = table
        gnss = parts["gnss"]
        backend = take(gnss, "backend", "none", str, file=file, where="gnss")
        if backend == "none" and gnss:
            raise ConfigError(
                f"options {sorted(gnss)} without a backend", file=file, key="gnss.backend"
            )
        kwargs["gnss_backend"] = None if backend == "none" else backend
        kwargs["gnss_options"] = gnss
        kwargs["controller"] = parts["controller"]
        cfg = cls(**kwargs, source_file=file)
        # Validate now, with the file's name in the message.
        cfg.controller_params()
        cfg.open_gnss()
        return cfg


def compile_controller(params: ctl.IvuParams | None = None) -> None:
    """Compile the controller's loop and the marker detector (Numba caches them on disk).

    The daemon calls this before its clock starts; the HIL rig calls it once
    before it starts the agents, so that each loads the compiled code.
    """
    prm = params or ctl.IvuParams()
    st = ctl.init_state(1, prm)
    fr = ctl.Frames.make([0], rssi_dbm=-70.0, zone_lat_deg=9.0, zone_lon_deg=7.0, bearing_deg=0.0)
    inputs = ctl.TickInputs.make(
        1,
        time_s=1.0,
        speed_mps=10.0,
        odometer_m=0.0,
        frames=fr,
        gnss_valid=True,
        gnss_lat_deg=9.0,
        gnss_lon_deg=7.0,
        gnss_sigma_m=2.0,
        gnss_course_deg=0.0,
        gnss_time_s=1.0,
        marker_rsu_id=0,
        marker_odometer_m=0.0,
    )
    ctl.step(st, inputs, prm)
    scratch = mk.init(1)
    mk.frame(scratch, 0, 0, -60.0, 0.0)
    mk.tick(scratch, 0, 1.0)


def tables_digest(tables: SiteTables) -> str:
    """A digest of a site table (a saved state is restored only under the same table)."""
    h = hashlib.sha256()
    for a in (tables.ids, tables.tab, tables.noise):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


@dataclass
class _Frame:
    """A verified beacon (or an undecoded frame) heard since the last tick."""

    rsu_id: int
    rssi_dbm: float
    decoded: bool
    beacon: p.Beacon | None = None
    odometer_m: float = _NAN  # where it was heard (the last reading carried on)


#: Detector keys from here up are transmitters no beacon announced (the compact profile's):
#: the RSU and the distance their frames say, ``_UNANNOUNCED_KEYS + rsu_id * 65536 + raw``.
_UNANNOUNCED_KEYS = 1 << 34


def _unannounced_key(marker: p.MarkerFrame) -> int:
    return _UNANNOUNCED_KEYS + (int(marker.rsu_id) << 16) + round(marker.distance_m * 10)


class IvuAgent:
    """The IVU daemon (see the module docstring).

    Parameters
    ----------
    config
        The parsed configuration.
    radio, vehicle, limiter, gnss
        Backends to use instead of those the config names (tests, the rig).
        ``gnss`` is used as given (opened here if it is not yet).
    clock
        Wall clock [s, Unix epoch]: frame times, the verifier's ``now``.
    log, stop
        The JSON-lines log and the stop flag.
    """

    def __init__(
        self,
        config: IvuConfig,
        *,
        radio: RadioBus | None = None,
        vehicle: VehicleSource | None = None,
        limiter: SpeedLimiter | None = None,
        gnss: GnssSource | None = None,
        clock: Callable[[], float] = time.time,
        log: JsonLog | None = None,
        stop: StopFlag | None = None,
    ) -> None:
        self.config = config
        self.clock = clock
        self.log = log or JsonLog(config.log, component="ivu")
        self.stop = stop or StopFlag()
        self.tables = config.site_tables()
        self.params = config.controller_params(self.tables)
        self._tables_digest = tables_digest(self.tables)
        roots = []
        for path in config.trust_roots:
            try:
                roots.append(p.load_public_key_pem(path.read_bytes(), source=str(path)))
            except OSError as exc:
                raise AgentError(f"{path}: cannot read trust root: {exc.strerror}") from exc
        self.verifier = p.Verifier(
            roots,
            p.Tolerances(max_future_ms=config.max_future_ms, max_age_ms=config.max_age_ms),
            allow_compact=config.allow_compact or not config.secured,
            max_zone_distance_m=config.max_zone_distance_m,
            max_geometry_age_ms=config.max_geometry_age_ms,
        )
        self.counts: Counter[str] = Counter()
        config.state_dir.mkdir(parents=True, exist_ok=True)
        self._state_path = config.state_dir / "controller.pickle"
        self.first_boot = not self._state_path.exists()
        self.state, self.markers, self.last_limit_mps, self.restored = self._restore()
        # Without a usable state the last limit commanded rises no faster than the ramp.
        self._ramping = not self.restored and self.last_limit_mps < self.params.release_limit_mps
        self.radio = radio if radio is not None else self._open("radio")
        self.vehicle = vehicle if vehicle is not None else self._open("vehicle")
        self.limiter = limiter if limiter is not None else self._open("limiter")
        self.gnss = gnss if gnss is not None else config.open_gnss()
        self._gnss_next_try = -math.inf
        self._gnss_state = "none" if self.gnss is None else "closed"
        if self.gnss is not None and not self.gnss.closed:
            self._open_gnss(-math.inf)
        self._fix: GnssFix | None = None
        self._gnss_valid = False
        self._fix_used: GnssFix | None = None
        self._frames: list[_Frame] = []
        # What each unannounced transmitter's latest frame said, by its detector key.
        self._unannounced: dict[int, p.MarkerFrame] = {}
        self._last_vehicle: VehicleReading | None = None
        self.last_commands: ctl.Commands | None = None
        self.started_s = clock()
        self._last_tick_s: float | None = None
        self._next_status = self.started_s
        self._last_reject_log: dict[str, float] = {}
        self.ticks = 0
        self.alarm = False
        self.limiter_fault: str | None = None

    # -- start-up -------------------------------------------------------------------------
    def _open(self, what: str) -> Any:
        c = self.config
        try:
            if what == "radio":
                opts = dict(c.radio_options)
                if c.radio_backend == "udp":
                    opts.setdefault("listen", True)
                return open_radio(c.radio_backend, **opts)
            if what == "vehicle":
                return open_vehicle(c.vehicle_source, **c.vehicle_options)
            return open_limiter(c.limiter_backend, **c.limiter_options)
        except ParameterError as exc:
            key = exc.name if exc.name.startswith(f"{what}.") else f"{what}.{exc.name}"
            raise ConfigError(
                f"{exc.value!r} is out of range: allowed {exc.allowed}",
                file=c.source_file,
                key=key,
            ) from exc
        except TypeError as exc:
            raise ConfigError(f"bad option: {exc}", file=c.source_file, key=what) from exc
        except (BackendError, OSError, ValueError) as exc:
            raise ConfigError(f"cannot open: {exc}", file=c.source_file, key=what) from exc

    def _open_gnss(self, now_s: float) -> None:
        """Connect the GNSS source; on failure go on without it and try again later."""
        assert self.gnss is not None
        try:
            self.gnss.open()
        except GnssError as exc:
            self._gnss_next_try = now_s + GNSS_RETRY_S
            if self._gnss_state != "unavailable":
                self.log.log("gnss_unavailable", error=str(exc), retry_s=GNSS_RETRY_S)
            self._gnss_state = "unavailable"
            return
        self._gnss_state = "open"

    def _fresh(self) -> tuple[ctl.IvuState, Any]:
        return ctl.init_state(1, self.params), mk.init(1)

    def _restore(self) -> tuple[ctl.IvuState, Any, float, bool]:
        state, markers = self._fresh()
        release = self.params.release_limit_mps
        try:
            blob = pickle.loads(self._state_path.read_bytes())
            saved_s = float(blob["saved_s"])
            last_limit = float(blob["last_limit_mps"])
            saved, saved_markers = blob["state"], blob["markers"]
            same = blob["params"] == self.params and blob["tables"] == self._tables_digest
        except FileNotFoundError:
            return state, markers, release, False
        except (
            OSError,
            pickle.UnpicklingError,
            KeyError,
            TypeError,
            ValueError,
            EOFError,
            AttributeError,
            ImportError,
        ) as exc:
            self.log.log("state_unreadable", path=str(self._state_path), error=str(exc))
            return state, markers, release, False
        if not math.isfinite(last_limit):
            last_limit = release
        last_limit = min(max(last_limit, 0.0), release)
        now = self.clock()
        age = now - saved_s
        try:
            layout_ok = (
                ctl.same_layout(saved, state)
                and saved.n == 1
                and isinstance(saved_markers, np.ndarray)
                and saved_markers.shape == markers.shape
            )
        except AttributeError:  # a state missing a field (same_layout reads them all)
            layout_ok = False
        if not layout_ok or not same:
            self.log.log(
                "state_discarded",
                reason="another controller version, parameters or site table",
                last_limit_kmh=round(mps_to_kmh(last_limit), 2),
            )
            return state, markers, last_limit, False
        if not 0 <= age <= self.config.state_max_age_s:
            # Too old to trust the controller's picture of the road; but the limit
            # last commanded still bounds how fast it may rise again.
            self.log.log(
                "state_discarded",
                reason=f"saved {age:.1f} s ago",
                last_limit_kmh=round(mps_to_kmh(last_limit), 2),
            )
            return state, markers, last_limit, False
        # The outage was not listening: move each tracked RSU's "last heard" on by it,
        # so that the controller does not take the dead time for a silence.
        live = saved.SI[:, :, lay.SI_ID] != -1
        saved.SF[:, :, lay.SF_HEARD_T][live] += max(age, 0.0)
        self.log.log(
            "state_restored",
            age_s=round(age, 3),
            mode=ctl.IvuMode(int(saved.mode[0])).name,
            last_limit_kmh=round(mps_to_kmh(last_limit), 2),
        )
        return saved, saved_markers, last_limit, True

    def _save(self, now_s: float) -> None:
        blob = {
            "saved_s": now_s,
            "last_limit_mps": self.last_limit_mps,
            "state": self.state,
            "markers": self.markers,
            "params": self.params,
            "tables": self._tables_digest,
        }
        atomic_write_bytes_nosync(
            self._state_path, pickle.dumps(blob, protocol=pickle.HIGHEST_PROTOCOL)
        )

    # -- receiving ------------------------------------------------------------------------
    def _reject(self, reason: str, now_s: float, detail: str) -> None:
        self.counts[f"rejected:{reason}"] += 1
        last = self._last_reject_log.get(reason, -math.inf)
        if now_s - last >= REJECT_LOG_S:  # one line per reason per 5 s, with the count
            self._last_reject_log[reason] = now_s
            self.log.log(
                "frame_rejected",
                reason=reason,
                detail=detail,
                count=self.counts[f"rejected:{reason}"],
            )

    def _gnss_read(self) -> GnssFix | None:
        """The latest usable fix, or ``None`` (no source, none yet, or unusable)."""
        g = self.gnss
        if g is None or self._gnss_state != "open":
            return None
        try:
            fix = g.read()
        except GnssError:
            return None
        return fix if fix is not None and fix.valid else None

    def position(self) -> tuple[float, float] | None:
        """The receiver's own position for the verifier (a usable GNSS fix), or ``None``."""
        fix = self._gnss_read()
        return None if fix is None else (fix.lat_deg, fix.lon_deg)

    def _odometer_at(self, t_s: float) -> float:
        """The odometer at ``t_s``: the last reading carried on at its speed [m]."""
        r = self._last_vehicle
        if r is None:
            return _NAN
        ahead = min(max(t_s - r.time_s, 0.0), self.config.vehicle_timeout_s)
        return r.odometer_m + r.speed_mps * ahead

    def handle(self, msg: RadioMessage) -> None:
        """Verify one received frame and put what it says where it belongs."""
        now_ms = int(msg.timestamp_s * 1000)
        try:
            result = self.verifier.process(msg.data, now_ms, position=self.position())
        except FrameError as exc:
            self._reject(type(exc).__name__, msg.timestamp_s, str(exc))
            if not self.config.secured and math.isfinite(msg.rssi_dbm):
                # The paper's fallback: heard, not decoded (the controller counts them).
                odo = self._odometer_at(msg.timestamp_s)
                self._frames.append(_Frame(-1, msg.rssi_dbm, False, None, odo))
            return
        except UnannouncedMarkerError as exc:
            self._reject(type(exc).__name__, msg.timestamp_s, str(exc))
            if not self.config.secured:
                # Its beacon unheard: the compact profile still slows for the zone it names.
                marker = p.decode_frame(msg.data)
                assert isinstance(marker, p.MarkerFrame)
                key = _unannounced_key(marker)
                table = self._unannounced
                table.pop(key, None)
                table[key] = marker  # the latest last
                if len(table) > 4 * mk.SLOTS:  # a flood of made-up RSUs cannot grow it
                    del table[next(iter(table))]
                self._marker_frame(key, msg)
            return
        except (VerificationError, ParameterError) as exc:
            self._reject(type(exc).__name__, msg.timestamp_s, str(exc))
            return
        if isinstance(result, p.Beacon):
            self._beacon(result, msg)
        elif isinstance(result, p.MarkerFrame):
            # The detector follows each transmitter: a group's two share their RSU.
            self._marker_frame(2 * int(result.rsu_id) + int(self.verifier.is_lead(result)), msg)
        elif isinstance(result, p.GeometryFrame):
            self.counts["geometry_frames"] += 1  # the verifier keeps it for compact beacons
        elif isinstance(result, p.Certificate):
            self.counts["certificates"] += 1
        elif isinstance(result, p.Revocation):
            self.counts["revocations"] += 1
            self.log.log(
                "revocation",
                issuer=result.issuer_id.hex(),
                digests=[d.hex() for d in result.digests],
                next_update_ms=result.next_update_ms,
            )
        else:  # a message type this agent does not know: counted, never acted upon
            self.counts[f"ignored:{type(result).__name__}"] += 1

    def _marker_frame(self, key: int, msg: RadioMessage) -> None:
        self.counts["marker_frames"] += 1
        odo = self._odometer_at(msg.timestamp_s)
        if math.isfinite(msg.rssi_dbm) and math.isfinite(odo):
            mk.frame(self.markers, 0, key, float(msg.rssi_dbm), odo)
        else:
            self.counts["marker_frames_unplaced"] += 1

    def _marker_pass(self, key: int) -> dict[str, Any]:
        """The controller's marker inputs for the detector's confirmed pass ``key`` (-1: none)."""
        if key < 0:
            return {"marker_rsu_id": -1}
        if key >= _UNANNOUNCED_KEYS:
            m = self._unannounced.pop(key, None)
            if m is None:  # a restarted agent: the pass outlived what its frames said
                return {"marker_rsu_id": -1}
            return {
                "marker_rsu_id": m.rsu_id,
                "marker_distance_m": m.distance_m,
                "marker_zone_speed_kmh": m.zone_speed_kmh,
                "marker_zone_length_m": m.zone_length_m,
            }
        return {"marker_rsu_id": key // 2, "marker_lead": key % 2 == 1}

    def _beacon(self, beacon: p.Beacon, msg: RadioMessage) -> None:
        self.counts["beacons"] += 1
        if beacon.test_mode:
            self.counts["test_mode_beacons"] += 1
            return
        if not beacon.enabled:
            self.counts["disabled_beacons"] += 1
            return
        if not math.isfinite(msg.rssi_dbm):
            self.counts["beacons_without_rssi"] += 1  # the controller ranges on the RSSI
            return
        odo = self._odometer_at(msg.timestamp_s)
        self._frames.append(_Frame(beacon.rsu_id, msg.rssi_dbm, True, beacon, odo))

    def _frames_input(self) -> ctl.Frames:
        frames, self._frames = self._frames, []
        if not frames:
            return ctl.Frames.empty()

        def col(fn: Callable[[_Frame], Any]) -> list[Any]:
            return [fn(f) for f in frames]

        def opt(value: float | None) -> float:
            return _NAN if value is None else float(value)

        def payload(f: _Frame, name: str) -> float:
            return _NAN if f.beacon is None else opt(getattr(f.beacon, name))

        return ctl.Frames.make(
            np.zeros(len(frames), dtype=np.int64),
            rsu_id=col(lambda f: f.rsu_id),
            rssi_dbm=col(lambda f: f.rssi_dbm),
            decoded=col(lambda f: f.decoded),
            verified=col(lambda f: f.decoded),
            zone_speed_kmh=col(lambda f: payload(f, "zone_speed_kmh")),
            zone_length_m=col(lambda f: payload(f, "zone_length_m")),
            zone_offset_m=col(lambda f: payload(f, "zone_offset_m")),
            marker_offset_m=col(lambda f: payload(f, "marker_distance_m")),
            bearing_deg=col(lambda f: payload(f, "bearing_deg")),
            zone_lat_deg=col(lambda f: payload(f, "zone_lat_deg")),
            zone_lon_deg=col(lambda f: payload(f, "zone_lon_deg")),
            odometer_m=col(lambda f: f.odometer_m),
        )

    # -- one tick -------------------------------------------------------------------------
    def _vehicle(self, now_s: float) -> VehicleReading | None:
        reading = self.vehicle.read(now_s)
        if reading is not None:
            self._last_vehicle = reading
            return reading
        last = self._last_vehicle
        if last is not None and now_s - last.time_s <= self.config.vehicle_timeout_s:
            return last
        return None

    def _gnss_inputs(self, now_s: float) -> dict[str, Any]:
        """The tick's GNSS fields of :class:`TickInputs` (``gnss_valid`` False: none)."""
        g = self.gnss
        if g is not None and self._gnss_state == "unavailable" and now_s >= self._gnss_next_try:
            self._open_gnss(now_s)
        fix = None
        raw = None
        if g is not None and self._gnss_state == "open":
            try:
                raw = g.read()
            except GnssError:
                raw = None
            fix = raw if raw is not None and raw.valid else None
        self._note_gnss(raw, fix, now_s)
        if fix is None:
            return {"gnss_valid": False}
        assert g is not None
        # The fix's arrival on this agent's clock; the receiver's own time when it agrees.
        arrival = now_s - max(g.clock() - fix.stamp_s, 0.0)
        when = fix.time_s if abs(fix.time_s - arrival) <= GNSS_CLOCK_AGREEMENT_S else arrival
        self._fix_used = fix
        self.counts["gnss_ticks"] += 1
        return {
            "gnss_valid": True,
            "gnss_lat_deg": fix.lat_deg,
            "gnss_lon_deg": fix.lon_deg,
            "gnss_sigma_m": fix.sigma_m,
            "gnss_course_deg": fix.course_deg,
            "gnss_time_s": when,
        }

    def _note_gnss(self, raw: GnssFix | None, fix: GnssFix | None, now_s: float) -> None:
        """Log GNSS coming and going (one line at each change, with the reason)."""
        if self.gnss is None:
            return
        valid = fix is not None
        if valid != self._gnss_valid:
            if fix is not None:
                self.log.log(
                    "gnss_fix", lat_deg=fix.lat_deg, lon_deg=fix.lon_deg,
                    sigma_m=round(fix.sigma_m, 2), source=fix.source,
                )  # fmt: skip
            else:
                self.log.log("gnss_lost", reason=raw.reason if raw is not None else "no report")
            self._gnss_valid = valid
        if fix is None and raw is not None:
            self.counts["gnss_unusable_ticks"] += 1
        self._fix = raw

    def tick(self, now_s: float) -> ctl.Commands | None:
        """Run the controller once on what was heard since the last tick."""
        reading = self._vehicle(now_s)
        dt = 0.0 if self._last_tick_s is None else max(0.0, now_s - self._last_tick_s)
        self._last_tick_s = now_s
        frames = self._frames_input()
        gnss = self._gnss_inputs(now_s)
        if reading is None:
            self.counts["no_vehicle_data"] += 1
            # No speed, no odometry: no new restriction; any limit goes, gently.
            self._ramping = True
            self._command(self.params.release_limit_mps, now_s, dt, int(self.state.mode[0]), False)
            return None
        if self.config.road_start and self.first_boot and self.ticks == 0:
            self.state.listening_since(reading.odometer_m)
            self.state.no_pole_before(reading.odometer_m)
        key, fix_odo = mk.tick(self.markers, 0, self._odometer_at(now_s))
        passed = self._marker_pass(int(key))
        if passed["marker_rsu_id"] >= 0:
            self.counts["marker_passes"] += 1
            self.log.log(
                "marker_pass", rsu_id=int(passed["marker_rsu_id"]),
                lead=bool(passed.get("marker_lead", False)),
                announced=key < _UNANNOUNCED_KEYS, odometer_m=round(float(fix_odo), 2),
                behind_m=round(self._odometer_at(now_s) - float(fix_odo), 2),
            )  # fmt: skip
        inputs = ctl.TickInputs.make(
            1,
            time_s=reading.time_s,
            speed_mps=reading.speed_mps,
            odometer_m=reading.odometer_m,
            frames=frames,
            exempt=self.config.exempt,
            heading_deg=_NAN if reading.heading_deg is None else reading.heading_deg,
            marker_odometer_m=float(fix_odo),
            **passed,
            **gnss,
        )
        self.state, commands = ctl.step(self.state, inputs, self.params)
        self.last_commands = commands
        self.ticks += 1
        limit = float(commands.limit_mps[0])
        for tr in ctl.transitions(commands):
            self.log.log(
                "transition",
                from_state=tr.from_mode.name,
                to_state=tr.to_mode.name,
                t=round(reading.time_s, 3),
                speed_kmh=round(mps_to_kmh(reading.speed_mps), 2),
                odometer_m=round(reading.odometer_m, 2),
                limit_kmh=round(mps_to_kmh(limit), 2),
                distance_estimate_m=float(commands.distance_estimate_m[0]),
                direction=int(commands.direction[0]),
                rsu_id=int(commands.rsu_id[0]),
                fallback=bool(commands.fallback[0]),
            )
        self._note_alarm(bool(commands.alarm[0]), commands, reading)
        self._command(limit, now_s, dt, int(commands.state[0]), bool(commands.fallback[0]))
        return commands

    def _note_alarm(self, alarm: bool, c: ctl.Commands, reading: VehicleReading) -> None:
        """Log the alarm (GNSS and the radio disagree beyond their errors) as it comes and goes."""
        if alarm:
            self.counts["alarm_ticks"] += 1
        if alarm == self.alarm:
            return
        self.alarm = alarm
        fix = self._fix_used
        if alarm:
            self.counts["alarms"] += 1
            self.log.log(
                "alarm",
                reason="GNSS and the radio disagree on where the zone is",
                rsu_id=int(c.rsu_id[0]),
                odometer_m=round(reading.odometer_m, 2),
                speed_kmh=round(mps_to_kmh(reading.speed_mps), 2),
                limit_kmh=round(mps_to_kmh(float(c.limit_mps[0])), 2),
                distance_estimate_m=float(c.distance_estimate_m[0]),
                gnss_lat_deg=None if fix is None else fix.lat_deg,
                gnss_lon_deg=None if fix is None else fix.lon_deg,
            )
        else:
            self.log.log("alarm_cleared", odometer_m=round(reading.odometer_m, 2))

    def _command(
        self, target_mps: float, now_s: float, dt: float, state: int, fallback: bool
    ) -> None:
        """Send the limit (rising at most at the ramp while ramping); read the limiter."""
        release = self.limiter.release_limit_mps
        if not math.isfinite(target_mps):
            target_mps = release
        limit = target_mps
        if self._ramping:
            ceiling = self.last_limit_mps + self.config.restart_ramp_mps2 * dt
            if target_mps > ceiling:
                limit = ceiling
            else:
                self._ramping = False  # the controller's own limit is at or below the ramp
        limit = min(max(limit, 0.0), release)
        self.last_limit_mps = limit
        try:
            if limit >= release:
                self.limiter.release(now_s, state=state)
            else:
                self.limiter.set_limit(limit, now_s, state=state, fallback=fallback)
            st = self.limiter.status(now_s)
        except RfBumpError as exc:
            self.counts["limiter_errors"] += 1
            self._reject("limiter", now_s, str(exc))
        else:
            self.limiter_fault = st.fault
            if st.fault is not None and self.ticks > 10:  # it needs a tick or two to answer
                self.counts[f"limiter_fault:{st.fault}"] += 1
        self._save(now_s)

    # -- status ---------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        """The agent's status and telemetry (``status.json``)."""
        now = self.clock()
        c = self.last_commands
        mode = ctl.IvuMode(int(self.state.mode[0])).name
        fix = self._fix
        gnss: dict[str, Any] | None = None
        if self.gnss is not None:
            gnss = {
                "backend": self.config.gnss_backend or self.gnss.name,
                "state": self._gnss_state,
                "valid": bool(fix is not None and fix.valid),
                "reason": None if fix is None else (fix.reason or None),
                "lat_deg": None if fix is None else fix.lat_deg,
                "lon_deg": None if fix is None else fix.lon_deg,
                "sigma_m": None if fix is None else fix.sigma_m,
                "counters": self.gnss.counters(),
            }
        return {
            "component": "ivu",
            "health": "ok" if self._last_vehicle is not None else "degraded",
            "updated_s": round(now, 3),
            "uptime_s": round(now - self.started_s, 3),
            "pid": os.getpid(),
            "state": mode,
            "limit_kmh": round(mps_to_kmh(self.last_limit_mps), 3),
            "distance_estimate_m": None if c is None else float(c.distance_estimate_m[0]),
            "direction": None if c is None else int(c.direction[0]),
            "rsu_id": None if c is None else int(c.rsu_id[0]),
            "alarm": self.alarm,
            "alarms": self.counts["alarms"],
            "restored": self.restored,
            "ticks": self.ticks,
            "counts": dict(self.counts),
            "radio": {
                "backend": self.config.radio_backend,
                "received": self.radio.received,
                "dropped": self.radio.dropped,
            },
            "gnss": gnss,
            "site_table": {
                "survey": None if self.config.survey is None else str(self.config.survey),
                "rsus": [int(i) for i in self.tables.ids[:-1]],
            },
            "certificates_cached": self.verifier.certificate_count,
            "limiter": {"backend": self.config.limiter_backend, "fault": self.limiter_fault},
        }

    def write_status(self) -> None:
        """Write ``status.json`` atomically."""
        body = json.dumps(jsonable(self.status()), indent=2, allow_nan=False)
        atomic_write_bytes_nosync(self.config.state_dir / "status.json", (body + "\n").encode())

    # -- loop -----------------------------------------------------------------------------
    def run(self, *, duration_s: float | None = None) -> None:
        """Run until stopped (SIGTERM/SIGINT) or for ``duration_s`` seconds."""
        compile_controller(self.params)  # before the clock starts (cached after the first run)
        self.log.log(
            "start",
            pid=os.getpid(),
            secured=self.config.secured,
            restored=self.restored,
            state=ctl.IvuMode(int(self.state.mode[0])).name,
            limiter=self.config.limiter_backend,
            radio=self.config.radio_backend,
            vehicle=self.config.vehicle_source,
            gnss=self.config.gnss_backend if self.gnss is not None else None,
            survey=None if self.config.survey is None else str(self.config.survey),
            site_table_rsus=[int(i) for i in self.tables.ids[:-1]],
        )
        t0 = self.clock()
        end = None if duration_s is None else t0 + duration_s
        next_tick = t0
        try:
            while not self.stop.is_set():
                now = self.clock()
                if end is not None and now >= end:
                    break
                while now < next_tick:
                    try:
                        msg = self.radio.recv(timeout_s=next_tick - now)
                    except RadioError as exc:
                        self._reject("radio", now, str(exc))
                        self.stop.wait(min(0.1, next_tick - now))
                        msg = None
                    if msg is not None:
                        self.handle(msg)
                    now = self.clock()
                self.tick(now)
                next_tick += self.config.tick_s
                if now - next_tick > self.config.tick_s:  # fell behind (a stall): don't burst
                    next_tick = now + self.config.tick_s
                if now >= self._next_status:
                    self.write_status()
                    self._next_status = now + self.config.status_interval_s
        finally:
            self.close()

    def close(self) -> None:
        """Write a last status, log ``stop`` and release the backends."""
        try:
            self.write_status()
        finally:
            self.log.log(
                "stop",
                ticks=self.ticks,
                counts=dict(self.counts),
                state=ctl.IvuMode(int(self.state.mode[0])).name,
            )
            parts: list[Any] = [self.radio, self.vehicle, self.limiter]
            if self.gnss is not None:
                parts.append(self.gnss)
            for part in parts:
                try:
                    part.close()
                except (RfBumpError, OSError) as exc:
                    self.log.log("close_error", part=type(part).__name__, error=str(exc))


def atomic_write_bytes_nosync(path: pathlib.Path, data: bytes) -> None:
    """Atomic replace without fsync: survives a process crash (not a power cut); cheap at 10 Hz."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


__all__ = ["IvuAgent", "IvuConfig", "compile_controller", "tables_digest"]
