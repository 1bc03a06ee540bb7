"""The roadside unit's agent: settings + schedule -> signed beacons -> radio.

Kept as one file (over 800 lines): the agent's loop, settings, schedule, status and send
path act on one state, in one order a reader follows top to bottom.

``rfbump rsu run --config rsu.toml`` runs :class:`RsuAgent`. Each loop it

* polls its settings source (a local file here; the management server's sync
  client plugs in through the same :class:`SettingsSource` hook) and applies
  new settings only when they validate and the RSU's certificate permits
  them; otherwise it logs why, keeps the last good settings and says so in
  its status;
* sends a signed beacon at ``beacon_rate_hz`` (10 Hz) while the zone is in
  force, a signed ``enabled = false`` beacon at ``disabled_rate_hz`` (1 Hz)
  outside the schedule or when disabled (why: :mod:`rfbump.rsu.schedule`),
  both capped by the power mode's rate (:mod:`rfbump.rsu.power`);
* sends its certificate frame every ``certificate_interval_s`` (1 s);
* puts the zone's surveyed geometry (zone start, RSU position, marker
  distance) into every signed beacon; unsigned (compact), whose beacons have
  no room for it, sends a geometry frame every ``geometry_interval_s`` (1 s)
  instead;
* while the zone is in force, in the normal power mode and with
  ``marker_enabled`` in its settings, sends marker frames at
  ``marker_rate_hz`` (100 Hz) on the marker's own radio (``[marker_radio]``)
  or, without one, on the beacon radio. A marker is a separate low-power
  transmitter beside the road: its frames are not counted in the RSU's
  radio power model;
* takes every sequence number from a :class:`~rfbump.rsu.state.SequenceStore`
  (never repeats across restarts);
* steps the power model, writes ``status.json`` atomically in its state
  directory (and serves it on ``/health`` if ``health_port`` is set), and logs
  JSON lines: ``start``, ``settings_applied``, ``settings_rejected``,
  ``marker`` (starts and stops),
  ``beaconing`` (active/disabled changes), ``power_mode``, ``radio_error``,
  ``telemetry``, ``stop``.

The config file (every key, with its default)::

    [rsu]
    rsu_id = 7                        # must match the certificate
    key_file = "rsu.key.pem"          # the RSU's P-256 private key (PEM)
    certificate_file = "rsu.cert.pem" # its certificate from the road authority
    state_dir = "state"               # sequence numbers, last good settings, status
    settings_file = "settings.toml"   # local settings source ("" = none: last good / defaults)
    settings_poll_s = 1.0
    beacon_rate_hz = 10.0
    disabled_rate_hz = 1.0
    certificate_interval_s = 1.0
    geometry_interval_s = 1.0         # unsigned (compact) only: the geometry frame's period
    max_zone_distance_m = 1000.0      # settings whose zone start lies farther from the RSU
                                      # position are refused (at most 1000)
    valid_for_s = 60.0                # beacon's valid_until horizon (capped by the schedule)
    test_mode = false                 # IVUs log but do not act
    status_interval_s = 1.0
    telemetry_interval_s = 10.0
    seq_block = 1000
    log = "-"                         # "-" stdout, "stderr", or a file
    health_address = "127.0.0.1"
    health_port = 0                   # 0 = no HTTP health endpoint
    marker_lead = false               # the marker group's lead transmitter is fitted:
                                      # its frames (MARKER_LEAD_M further) go out too

    [radio]
    backend = "udp"                   # or "serial"; other keys go to the backend
    address = "127.0.0.1"
    port = 47474

    [marker_radio]                    # optional: the marker's transmitter (as [radio]);
    backend = "udp"                   # without it marker frames go on the beacon radio
    port = 47475

    [power]                           # PowerParams fields, plus:
    initial_soc = 0.8                 # used only when no saved state exists

Relative paths are relative to the config file's directory.
"""

from __future__ import annotations

import dataclasses
import http.server
import json
import math
import os
import pathlib
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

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
from rfbump.backends.radio import RadioBus, open_radio
from rfbump.errors import (
    AgentError,
    ConfigError,
    ParameterError,
    PermissionExceededError,
    RadioError,
    RfBumpError,
    SettingsError,
    SettingsMissingError,
)
from rfbump.rsu import power as pw
from rfbump.rsu.schedule import is_active, next_change
from rfbump.rsu.settings import (
    MAX_ZONE_DISTANCE_M,
    RsuSettings,
    atomic_write_bytes,
    load_settings,
)
from rfbump.rsu.state import SequenceStore, SettingsStore


# --------------------------------------------------------------------- settings sources
class SettingsSource(ABC):
    """Where new settings come from: the hook for a local file or a server sync.

    :meth:`poll` is called every ``settings_poll_s``; it returns new settings
    when they changed since the last call, ``None`` when nothing changed, and
    raises :class:`~rfbump.errors.SettingsError` when what it found does not
    validate (the agent then keeps its last good settings). :meth:`report`
    receives what the agent applies and its status (a server sync sends it
    on); :meth:`close` is called at shutdown.
    """

    name = "source"

    @abstractmethod
    def poll(self) -> RsuSettings | None:
        """New settings, ``None`` if unchanged; :class:`SettingsError` if invalid."""

    def report(self, applied: RsuSettings, status: dict[str, Any]) -> None:  # noqa: B027
        """Told what is applied (called after each status write)."""

    def close(self) -> None:  # noqa: B027
        """Release resources."""


class NoSettingsSource(SettingsSource):
    """No source: the agent runs on its last good settings (or the paper's defaults)."""

    name = "none"

    def poll(self) -> RsuSettings | None:
        return None


class LocalFileSource(SettingsSource):
    """Settings from a local TOML/JSON file, re-read when it changes (mtime, size, inode).

    A change is read only once the file has stood still for one poll (an
    editor or ``cp`` that truncates and rewrites the file in place must not be
    caught half-way), and an empty file is refused (it is what a half-written
    save looks like). The first read, at start-up, is immediate. Writers
    should still replace the file atomically (write a temporary, rename).
    """

    name = "file"

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = pathlib.Path(path)
        self._stamp: tuple[int, int, int] | None = None  # last stamp read (valid or not)
        self._pending: tuple[int, int, int] | None = None  # changed, waiting to settle
        self._read_once = False
        self._missing_reported = False

    def poll(self) -> RsuSettings | None:
        try:
            st = self.path.stat()
        except FileNotFoundError:
            self._pending = None
            if not self._missing_reported:
                self._missing_reported = True
                self._stamp = None
                raise SettingsMissingError(
                    "file not found; keeping the settings in force", file=str(self.path)
                ) from None
            return None
        self._missing_reported = False
        stamp = (st.st_mtime_ns, st.st_size, st.st_ino)
        if stamp == self._stamp:
            self._pending = None
            return None
        if self._read_once and stamp != self._pending:
            self._pending = stamp  # changed since the last poll: let it settle first
            return None
        self._pending = None
        self._stamp = stamp  # remembered even if invalid: report a bad file once, not every poll
        self._read_once = True
        if st.st_size == 0:
            raise SettingsError(
                "empty file (a half-written save?); keeping the settings in force",
                file=str(self.path),
            )
        return load_settings(self.path)


# --------------------------------------------------------------------------- config
@dataclass(frozen=True)
class RsuConfig:
    """The RSU agent's configuration (module docstring lists every key)."""

    rsu_id: int
    key_file: pathlib.Path | None
    certificate_file: pathlib.Path | None
    state_dir: pathlib.Path
    settings_file: pathlib.Path | None = None
    settings_poll_s: float = 1.0
    beacon_rate_hz: float = 10.0
    disabled_rate_hz: float = 1.0
    certificate_interval_s: float = 1.0
    geometry_interval_s: float = 1.0
    max_zone_distance_m: float = MAX_ZONE_DISTANCE_M
    valid_for_s: float = 60.0
    test_mode: bool = False
    status_interval_s: float = 1.0
    telemetry_interval_s: float = 10.0
    seq_block: int = 1000
    log: str = "-"
    health_address: str = "127.0.0.1"
    health_port: int = 0
    marker_lead: bool = False
    radio_backend: str = "udp"
    radio_options: dict[str, Any] = field(default_factory=dict)
    marker_radio_backend: str | None = None
    marker_radio_options: dict[str, Any] = field(default_factory=dict)
    power: pw.PowerParams = field(default_factory=pw.PowerParams)
    initial_soc: float = 0.8
    source_file: str = "<config>"

    def __post_init__(self) -> None:
        checks = [
            ("rsu.rsu_id", 0 <= self.rsu_id <= 2**32 - 1, "[0, 2^32 - 1]"),
            ("rsu.settings_poll_s", 0 < self.settings_poll_s <= 3600, "(0, 3600]"),
            ("rsu.beacon_rate_hz", 0 < self.beacon_rate_hz <= 50, "(0, 50]"),
            ("rsu.disabled_rate_hz", 0 < self.disabled_rate_hz <= 50, "(0, 50]"),
            ("rsu.certificate_interval_s", 0.05 <= self.certificate_interval_s <= 60, "[0.05, 60]"),
            ("rsu.geometry_interval_s", 0.05 <= self.geometry_interval_s <= 60, "[0.05, 60]"),
            (
                "rsu.max_zone_distance_m",
                0 < self.max_zone_distance_m <= MAX_ZONE_DISTANCE_M,
                f"(0, {MAX_ZONE_DISTANCE_M:g}] m",
            ),
            ("rsu.valid_for_s", 1 <= self.valid_for_s <= 86400, "[1, 86400]"),
            ("rsu.status_interval_s", 0.05 <= self.status_interval_s <= 3600, "[0.05, 3600]"),
            ("rsu.telemetry_interval_s", 0.1 <= self.telemetry_interval_s <= 86400, "[0.1, 86400]"),
            ("rsu.seq_block", 1 <= self.seq_block <= 1_000_000, "[1, 1000000]"),
            ("rsu.health_port", 0 <= self.health_port <= 65535, "[0, 65535]"),
            ("power.initial_soc", 0 <= self.initial_soc <= 1, "[0, 1]"),
        ]
        for name, ok, allowed in checks:
            if not ok:
                raise ParameterError(name, getattr(self, name.split(".", 1)[1]), allowed)
        if (self.key_file is None) != (self.certificate_file is None):
            raise ConfigError(
                "key_file and certificate_file go together", file=self.source_file, key="rsu"
            )

    @classmethod
    def from_file(cls, path: str | os.PathLike[str]) -> RsuConfig:
        """Parse ``rsu.toml``; :class:`ConfigError` naming the file and key on any problem."""
        path = pathlib.Path(path)
        file = str(path)
        data = load_toml(path)
        base = path.parent
        rsu = section(data, "rsu", file=file)
        radio = section(data, "radio", file=file)
        marker_radio = section(data, "marker_radio", file=file)
        power = section(data, "power", file=file)
        no_leftovers(
            {k: v for k, v in data.items() if k not in ("rsu", "radio", "marker_radio", "power")},
            file=file,
            where="(top level)",
        )

        def t(key: str, default: Any, kind: Any) -> Any:
            return take(rsu, key, default, kind, file=file, where="rsu")

        if "rsu_id" not in rsu:
            raise ConfigError(
                "missing (the RSU's identifier, as in its certificate)", file=file, key="rsu.rsu_id"
            )
        key_file = t("key_file", "", str)
        cert_file = t("certificate_file", "", str)
        settings_file = t("settings_file", "", str)
        kwargs: dict[str, Any] = dict(
            rsu_id=t("rsu_id", 0, int),
            key_file=resolve(base, key_file) if key_file else None,
            certificate_file=resolve(base, cert_file) if cert_file else None,
            state_dir=resolve(base, t("state_dir", "state", str)),
            settings_file=resolve(base, settings_file) if settings_file else None,
            settings_poll_s=t("settings_poll_s", 1.0, float),
            beacon_rate_hz=t("beacon_rate_hz", 10.0, float),
            disabled_rate_hz=t("disabled_rate_hz", 1.0, float),
            certificate_interval_s=t("certificate_interval_s", 1.0, float),
            geometry_interval_s=t("geometry_interval_s", 1.0, float),
            max_zone_distance_m=t("max_zone_distance_m", MAX_ZONE_DISTANCE_M, float),
            valid_for_s=t("valid_for_s", 60.0, float),
            test_mode=t("test_mode", False, bool),
            status_interval_s=t("status_interval_s", 1.0, float),
            telemetry_interval_s=t("telemetry_interval_s", 10.0, float),
            seq_block=t("seq_block", 1000, int),
            log=t("log", "-", str),
            health_address=t("health_address", "127.0.0.1", str),
            health_port=t("health_port", 0, int),
            marker_lead=t("marker_lead", False, bool),
        )
        no_leftovers(rsu, file=file, where="rsu")
        kwargs["radio_backend"] = take(radio, "backend", "udp", str, file=file, where="radio")
        kwargs["radio_options"] = radio
        if "marker_radio" in data:
            kwargs["marker_radio_backend"] = take(
                marker_radio, "backend", "udp", str, file=file, where="marker_radio"
            )
            kwargs["marker_radio_options"] = marker_radio
        kwargs["initial_soc"] = take(power, "initial_soc", 0.8, float, file=file, where="power")
        known = {f.name for f in dataclasses.fields(pw.PowerParams)}
        unknown = set(power) - known
        if unknown:
            raise ConfigError(
                f"unknown key(s) {sorted(unknown)}; allowed {sorted(known)}", file=file, key="power"
            )
        try:
            kwargs["power"] = pw.PowerParams(**{k: float(v) for k, v in power.items()})
            if kwargs["log"] not in ("-", "stderr"):
                kwargs["log"] = str(resolve(base, kwargs["log"]))
            return cls(**kwargs, source_file=file)
        except (ParameterError, TypeError, ValueError) as exc:
            raise ConfigError(str(exc), file=file) from exc


# ---------------------------------------------------------------------------- agent
class RsuAgent:
    """The RSU daemon (see the module docstring).

    Parameters
    ----------
    config
        Its configuration.
    source
        Settings source; default a :class:`LocalFileSource` on
        ``config.settings_file`` (or none).
    radio
        An open radio; default opened from ``config.radio_*``.
    marker_radio
        An open radio for the marker's frames; default opened from
        ``config.marker_radio_*``, or the beacon radio if there is none.
    clock
        Wall clock [s, Unix epoch] (injected in tests).
    """

    def __init__(
        self,
        config: RsuConfig,
        *,
        source: SettingsSource | None = None,
        radio: RadioBus | None = None,
        marker_radio: RadioBus | None = None,
        clock: Callable[[], float] = time.time,
        log: JsonLog | None = None,
        stop: StopFlag | None = None,
    ) -> None:
        self.config = config
        self.clock = clock
        self.log = log or JsonLog(config.log, component="rsu")
        self.stop = stop or StopFlag()
        config.state_dir.mkdir(parents=True, exist_ok=True)
        self.signer = self._load_identity()
        self.seq = SequenceStore(config.state_dir / "seq.json", block=config.seq_block)
        self.store = SettingsStore(config.state_dir / "settings.json")
        if source is None:
            source = (
                LocalFileSource(config.settings_file)
                if config.settings_file
                else NoSettingsSource()
            )
        self.source = source
        self.settings_error: str | None = None
        self.settings = self._initial_settings()
        self.radio = radio if radio is not None else self._open_radio()
        self.marker_radio = self._open_marker_radio() if marker_radio is None else marker_radio
        self.power_state = self._initial_power()
        self.started_s = clock()
        self.beacons_sent = 0
        self.certificates_sent = 0
        self.geometry_frames_sent = 0
        self.markers_sent = 0
        self._marker_seq = 0
        self._marker_on = False
        self.radio_errors = 0
        self.last_radio_error: str | None = None
        self._last_radio_error_s = -math.inf
        self._frames_since_power = 0
        self._active: bool | None = None
        self._health: _HealthServer | None = None
        now = clock()
        self._next = {
            "beacon": now,
            "cert": now,
            "geometry": now,
            "marker": now,
            "settings": now + config.settings_poll_s,
            "status": now,
            "telemetry": now + config.telemetry_interval_s,
        }
        self._last_power_s = now

    # -- start-up -------------------------------------------------------------------------
    def _load_identity(self) -> p.Signer | None:
        c = self.config
        if c.key_file is None or c.certificate_file is None:
            return None
        try:
            key = p.load_private_key_pem(c.key_file.read_bytes(), source=str(c.key_file))
            cert = p.load_certificate(c.certificate_file.read_bytes())
        except OSError as exc:
            raise AgentError(f"cannot read the RSU's key or certificate: {exc}") from exc
        if cert.rsu_id != c.rsu_id:
            raise AgentError(
                f"{c.certificate_file}: certificate is for RSU {cert.rsu_id}, "
                f"config says rsu_id = {c.rsu_id}"
            )
        try:
            return p.Signer(key, cert)
        except ParameterError as exc:
            raise AgentError(f"{c.key_file} does not match {c.certificate_file}: {exc}") from exc

    def _permission_problem(self, s: RsuSettings) -> str | None:
        """Why ``s`` may not be applied here (site limit, certificate), or ``None``."""
        far = s.zone_distance_problem(self.config.max_zone_distance_m)
        if far is not None:
            return f"zone_lat_deg/zone_lon_deg: must be {far} (rsu.max_zone_distance_m)"
        if self.signer is None:
            return None
        perm = self.signer.certificate.permissions
        if perm.region is not None:
            try:
                perm.region.check(s)  # every IVU would refuse beacons naming these positions
            except PermissionExceededError as exc:
                return str(exc)
        if s.zone_speed_kmh < perm.min_zone_speed_kmh:
            return (
                f"zone_speed_kmh = {s.zone_speed_kmh:g} is below the certificate's minimum "
                f"{perm.min_zone_speed_kmh:g} km/h"
            )
        if s.zone_length_m > perm.max_zone_length_m:
            return (
                f"zone_length_m = {s.zone_length_m:g} exceeds the certificate's maximum "
                f"{perm.max_zone_length_m:g} m"
            )
        return None

    def _initial_settings(self) -> RsuSettings:
        last_good = self.store.load()
        try:
            new = self.source.poll()
        except SettingsError as exc:
            if last_good is None and not isinstance(self.source, NoSettingsSource):
                if isinstance(exc, SettingsMissingError):
                    self._reject(str(exc) + " (no settings applied before: paper defaults)")
                    return RsuSettings()
                raise SettingsError(
                    f"{exc}; refusing to start: there are no last good settings to keep"
                ) from exc
            self._reject(str(exc))
            return last_good or RsuSettings()
        if new is not None:
            problem = self._permission_problem(new)
            if problem is None:
                self._applied(new, origin=self.source.name, previous=last_good)
                return new
            if last_good is None:
                raise SettingsError(
                    f"{problem}; refusing to start: there are no last good settings to keep"
                )
            self._reject(problem)
        base = last_good or RsuSettings()
        problem = self._permission_problem(base)
        if problem is not None:
            raise AgentError(
                f"the settings in force are not permitted by the certificate: {problem}"
            )
        return base

    def _open_radio(self) -> RadioBus:
        return self._open(self.config.radio_backend, self.config.radio_options, "radio")

    def _open_marker_radio(self) -> RadioBus:
        backend = self.config.marker_radio_backend
        if backend is None:
            return self.radio
        return self._open(backend, self.config.marker_radio_options, "marker_radio")

    def _open(self, backend: str, options: dict[str, Any], key: str) -> RadioBus:
        options = dict(options)
        if backend == "udp":
            options.setdefault("listen", False)
        try:
            return open_radio(backend, **options)
        except ParameterError as exc:
            raise ConfigError(str(exc), file=self.config.source_file, key=key) from exc

    def _initial_power(self) -> pw.PowerState:
        path = self.config.state_dir / "power.json"
        soc = self.config.initial_soc
        mode = pw.PowerMode.NORMAL
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            soc = float(data["soc"])
            mode = pw.PowerMode(data["mode"])
        except (OSError, ValueError, KeyError, TypeError):
            pass  # first start (or unreadable): start from initial_soc
        soc = min(1.0, max(0.0, soc))
        return pw.PowerState(soc=soc, mode=pw.next_mode(mode, soc, self.config.power))

    # -- settings -------------------------------------------------------------------------
    def _reject(self, message: str) -> None:
        self.settings_error = message
        self.log.log(
            "settings_rejected",
            error=message,
            keeping_version=getattr(self, "settings", None) and self.settings.version,
        )

    def _applied(self, new: RsuSettings, *, origin: str, previous: RsuSettings | None) -> None:
        self.settings_error = None
        if previous != new:
            self.store.save(new)
        self.log.log(
            "settings_applied",
            origin=origin,
            version=new.version,
            settings=new.to_dict(),
            changed=previous != new,
        )

    def poll_settings(self) -> None:
        """Ask the source for new settings; apply them or keep the last good ones."""
        try:
            new = self.source.poll()
        except SettingsError as exc:
            self._reject(str(exc))
            return
        except RfBumpError as exc:  # e.g. the server is unreachable: carry on
            self.log.log("settings_source_error", source=self.source.name, error=str(exc))
            return
        if new is None:
            return
        problem = self._permission_problem(new)
        if problem is not None:
            self._reject(problem)
            return
        previous, self.settings = self.settings, new
        self._applied(new, origin=self.source.name, previous=previous)

    # -- beacons --------------------------------------------------------------------------
    def active_at(self, now_s: float) -> bool:
        """Whether the zone is in force at ``now_s`` (enabled and inside the schedule)."""
        return is_active(self.settings, datetime.fromtimestamp(now_s, UTC))

    def beacon_rate_hz(self, active: bool) -> float:
        """The beacon rate now: configured rate, capped by the power mode."""
        base = self.config.beacon_rate_hz if active else self.config.disabled_rate_hz
        return min(base, self.config.power.beacon_rate_hz(self.power_state.mode))

    def make_beacon(self, now_s: float) -> p.Beacon:
        """The beacon for ``now_s`` with the next sequence number."""
        when = datetime.fromtimestamp(now_s, UTC)
        active = is_active(self.settings, when)
        now_ms = int(now_s * 1000)
        valid_until = now_ms + int(self.config.valid_for_s * 1000)
        change = next_change(self.settings, when)
        if change is not None:
            valid_until = max(now_ms, min(valid_until, int(change.timestamp() * 1000)))
        s = self.settings
        return p.Beacon(
            rsu_id=self.config.rsu_id,
            seq=self.seq.next(),
            time_ms=now_ms,
            zone_speed_kmh=s.zone_speed_kmh,
            zone_length_m=s.zone_length_m,
            zone_offset_m=s.zone_offset_m,
            valid_until_ms=valid_until,
            bearing_deg=None if s.carriageway is None else float(s.carriageway),
            enabled=active,
            test_mode=self.config.test_mode,
            zone_lat_deg=s.zone_lat_deg,
            zone_lon_deg=s.zone_lon_deg,
            rsu_lat_deg=s.rsu_lat_deg,
            rsu_lon_deg=s.rsu_lon_deg,
            marker_distance_m=s.announced_marker_m,
        )

    def make_geometry_frame(self, now_s: float) -> p.GeometryFrame:
        """The geometry frame for ``now_s`` (what compact beacons have no room for)."""
        s = self.settings
        return p.GeometryFrame(
            rsu_id=self.config.rsu_id,
            time_mod_ms=int(now_s * 1000) % 65536,
            zone_lat_deg=s.zone_lat_deg,
            zone_lon_deg=s.zone_lon_deg,
            rsu_lat_deg=s.rsu_lat_deg,
            rsu_lon_deg=s.rsu_lon_deg,
            marker_distance_m=s.announced_marker_m,
        )

    def marker_on(self, now_s: float) -> bool:
        """Whether the marker transmits now: enabled, zone in force, normal power."""
        return (
            self.settings.marker_enabled
            and self.active_at(now_s)
            and self.power_state.mode is pw.PowerMode.NORMAL
        )

    def send_marker(self, now_s: float) -> bool:
        """Transmit one marker frame (if the marker is on); return whether it was sent."""
        on = self.marker_on(now_s)
        if on != self._marker_on:
            self._marker_on = on
            self.log.log(
                "marker",
                on=on,
                distance_m=self.settings.marker_distance_m,
                rate_hz=self.settings.marker_rate_hz,
            )
        if not on:
            return False
        distance = self.settings.marker_distance_m
        assert distance is not None  # the settings require it with the marker enabled
        seq = self._marker_seq
        # The zone as the beacon says it, for an IVU that hears the marker but not the beacon.
        zone = {"zone_speed_kmh": self.settings.zone_speed_kmh,
                "zone_length_m": self.settings.zone_length_m}  # fmt: skip
        frame = p.MarkerFrame(self.config.rsu_id, distance, seq, **zone).to_bytes()
        sent = self._send(frame, now_s, self.marker_radio, counted=False)
        if self.config.marker_lead:
            # The group's lead, MARKER_LEAD_M further out, on the same schedule.
            lead_m = distance + p.MARKER_LEAD_M
            lead = p.MarkerFrame(self.config.rsu_id, lead_m, seq, **zone).to_bytes()
            sent = self._send(lead, now_s, self.marker_radio, counted=False) or sent
        if sent:
            self._marker_seq = (seq + 1) % 65536
            self.markers_sent += 1
        return sent

    def _send(
        self, frame: bytes, now_s: float, radio: RadioBus | None = None, *, counted: bool = True
    ) -> bool:
        try:
            (self.radio if radio is None else radio).send(frame)
        except RadioError as exc:
            self.radio_errors += 1
            self.last_radio_error = str(exc)
            if now_s - self._last_radio_error_s > 5.0:  # at most one log line per 5 s
                self.log.log("radio_error", error=str(exc), errors=self.radio_errors)
                self._last_radio_error_s = now_s
            return False
        if counted:
            self._frames_since_power += 1
        return True

    def send_beacon(self, now_s: float) -> p.Beacon:
        """Build, sign and transmit one beacon."""
        beacon = self.make_beacon(now_s)
        if beacon.enabled != self._active:
            self.log.log(
                "beaconing",
                active=beacon.enabled,
                seq=beacon.seq,
                rate_hz=self.beacon_rate_hz(beacon.enabled),
                reason="in force"
                if beacon.enabled
                else ("disabled" if not self.settings.enabled else "outside schedule"),
            )
            self._active = beacon.enabled
        if self.signer is not None:
            frame = self.signer.sign_beacon(beacon)
        else:  # the geometry goes in its own frame (run_once)
            frame = p.encode_compact(beacon.without_geometry())
        if self._send(frame, now_s):
            self.beacons_sent += 1
        return beacon

    # -- status and power -----------------------------------------------------------------
    def step_power(self, now_s: float) -> None:
        """Advance the battery model to ``now_s``."""
        dt = max(0.0, now_s - self._last_power_s)
        old = self.power_state.mode
        self.power_state = pw.step(
            self.power_state,
            datetime.fromtimestamp(now_s, UTC),
            dt,
            self._frames_since_power,
            self.config.power,
        )
        self._frames_since_power = 0
        self._last_power_s = now_s
        if self.power_state.mode is not old:
            self.log.log(
                "power_mode",
                mode=self.power_state.mode.value,
                previous=old.value,
                soc=round(self.power_state.soc, 4),
            )

    def status(self) -> dict[str, Any]:
        """The agent's status (what ``status.json`` and ``/health`` show)."""
        now = self.clock()
        recent_radio_error = now - self._last_radio_error_s < 10.0
        health = "ok"
        if (
            self.settings_error
            or recent_radio_error
            or self.power_state.mode is not pw.PowerMode.NORMAL
        ):
            health = "degraded"
        ps = self.power_state
        return {
            "component": "rsu",
            "rsu_id": self.config.rsu_id,
            "health": health,
            "updated_s": round(now, 3),
            "uptime_s": round(now - self.started_s, 3),
            "pid": os.getpid(),
            "active": bool(self._active),
            "settings": self.settings.to_dict(),
            "settings_version": self.settings.version,
            "settings_source": self.source.name,
            "settings_error": self.settings_error,
            "signed": self.signer is not None,
            "next_seq": self.seq.peek,
            "beacons_sent": self.beacons_sent,
            "certificates_sent": self.certificates_sent,
            "geometry_frames_sent": self.geometry_frames_sent,
            "markers_sent": self.markers_sent,
            "marker_on": self._marker_on,
            "beacon_rate_hz": self.beacon_rate_hz(bool(self._active)),
            "radio": {
                "backend": self.config.radio_backend,
                "sent": self.radio.sent,
                "errors": self.radio_errors,
                "last_error": self.last_radio_error,
            },
            "power": {
                "soc": round(ps.soc, 5),
                "mode": ps.mode.value,
                "solar_w": round(ps.solar_w, 3),
                "load_w": round(ps.load_w, 4),
                "energy_in_wh": round(ps.energy_in_wh, 4),
                "energy_out_wh": round(ps.energy_out_wh, 4),
            },
        }

    def write_status(self) -> dict[str, Any]:
        """Write ``status.json`` and ``power.json`` atomically; hand the status to the source."""
        status = self.status()
        d = self.config.state_dir
        atomic_write_bytes(
            d / "status.json", (json.dumps(jsonable(status), indent=2) + "\n").encode()
        )
        atomic_write_bytes(
            d / "power.json",
            json.dumps({"soc": self.power_state.soc, "mode": self.power_state.mode.value}).encode(),
        )
        try:
            self.source.report(self.settings, status)
        except RfBumpError as exc:
            self.log.log("settings_source_error", source=self.source.name, error=str(exc))
        return status

    # -- loop -----------------------------------------------------------------------------
    def run_once(self, now_s: float) -> float:
        """Do whatever is due at ``now_s``; return the time of the next due task."""
        n = self._next
        c = self.config
        if now_s >= n["settings"]:
            self.poll_settings()
            n["settings"] = now_s + c.settings_poll_s
        # the certificate goes first, so that the very first beacon can be verified
        if now_s >= n["cert"] and self.signer is not None:
            if self._send(self.signer.certificate_frame(), now_s):
                self.certificates_sent += 1
            n["cert"] = now_s + c.certificate_interval_s
        if now_s >= n["beacon"]:
            beacon = self.send_beacon(now_s)
            period = 1.0 / self.beacon_rate_hz(beacon.enabled)
            n["beacon"] = _next_due(n["beacon"], now_s, period)
        if now_s >= n["geometry"] and self.signer is None:
            geometry = self.make_geometry_frame(now_s)
            if geometry.has_geometry and self._send(geometry.to_bytes(), now_s):
                self.geometry_frames_sent += 1
            n["geometry"] = now_s + c.geometry_interval_s
        if now_s >= n["marker"]:
            if self.send_marker(now_s) or self._marker_on:
                n["marker"] = _next_due(n["marker"], now_s, 1.0 / self.settings.marker_rate_hz)
            else:  # off: look again with the next settings poll or status, not at 100 Hz
                n["marker"] = now_s + min(c.settings_poll_s, c.status_interval_s)
        if now_s >= n["status"]:
            self.step_power(now_s)
            self.write_status()
            n["status"] = now_s + c.status_interval_s
        if now_s >= n["telemetry"]:
            st = self.status()
            self.log.log(
                "telemetry",
                beacons_sent=st["beacons_sent"],
                active=st["active"],
                next_seq=st["next_seq"],
                power=st["power"],
                radio=st["radio"],
                health=st["health"],
            )
            n["telemetry"] = now_s + c.telemetry_interval_s
        idle = "cert" if self.signer is None else "geometry"
        return min(v for k, v in n.items() if k != idle)

    def run(self, *, duration_s: float | None = None) -> None:
        """Run until stopped (SIGTERM/SIGINT) or for ``duration_s`` seconds."""
        if self.config.health_port:
            self._health = _HealthServer(self, self.config.health_address, self.config.health_port)
        s = self.settings
        self.log.log(
            "start",
            rsu_id=self.config.rsu_id,
            pid=os.getpid(),
            signed=self.signer is not None,
            settings_version=s.version,
            next_seq=self.seq.peek,
            radio=self.config.radio_backend,
            soc=round(self.power_state.soc, 4),
            settings_error=self.settings_error,
        )
        end = None if duration_s is None else self.clock() + duration_s
        try:
            while not self.stop.is_set():
                now = self.clock()
                if end is not None and now >= end:
                    break
                wake = self.run_once(now)
                self.stop.wait(min(wake - self.clock(), 0.5))
        finally:
            self.close()

    def close(self) -> None:
        """Write a last status, log ``stop``, release the radio and the source."""
        try:
            self.write_status()
        finally:
            self.log.log("stop", beacons_sent=self.beacons_sent, next_seq=self.seq.peek)
            if self._health is not None:
                self._health.close()
            self.radio.close()
            if self.marker_radio is not self.radio:
                self.marker_radio.close()
            self.source.close()


class _HealthServer:
    """``GET /health`` (and ``/status``) -> the agent's status as JSON, on a thread."""

    def __init__(self, agent: RsuAgent, address: str, port: int) -> None:
        outer = agent

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                if self.path not in ("/health", "/status"):
                    self.send_error(404)
                    return
                body = json.dumps(outer.status()).encode()
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, format: str, *args: Any) -> None:
                return

        try:
            self.server = http.server.ThreadingHTTPServer((address, port), Handler)
        except OSError as exc:
            raise AgentError(f"cannot serve /health on {address}:{port}: {exc}") from exc
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


def _next_due(due_s: float, now_s: float, period_s: float) -> float:
    """The next time a periodic frame is due: on its grid, unless it fell a period behind."""
    return due_s + period_s if now_s - due_s < period_s else now_s + period_s


def read_status(config: RsuConfig) -> dict[str, Any]:
    """The last ``status.json`` an agent wrote, with ``stale`` set if it is old."""
    path = config.state_dir / "status.json"
    try:
        status: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise AgentError(f"{path}: no status (has the agent run?): {exc.strerror}") from exc
    except ValueError as exc:
        raise AgentError(f"{path}: unreadable status: {exc}") from exc
    age = time.time() - float(status.get("updated_s", 0))
    status["age_s"] = round(age, 3)
    status["stale"] = age > max(5.0, 5 * config.status_interval_s)
    if status["stale"]:
        status["health"] = "down"
    return status
