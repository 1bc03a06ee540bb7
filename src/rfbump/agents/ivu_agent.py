"""The in-vehicle unit's agent: radio frames -> verifier -> controller ``step`` -> limiter.

``rfbump ivu run --config ivu.toml`` runs :class:`IvuAgent`. Every tick
(``tick_s``, 0.1 s) it

1. drains the radio: each frame goes through the beacon verifier
   (:class:`rfbump.protocol.Verifier`): certificate frames fill its cache,
   revocations are applied, beacons are verified; anything that fails is
   counted by reason and dropped (never raised: junk, floods and forgeries
   must not stop the agent);
2. picks at most one beacon for the controller, as the controller wants: the
   newest verified beacon of the RSU it tracks, else the strongest; beacons
   with ``enabled = false`` or ``test_mode`` are logged but give the
   controller no frame;
3. reads the vehicle's speed and odometer (:mod:`rfbump.agents.vehicle_bus`),
   runs the same :func:`rfbump.ivu.controller.step` as the simulator, logs
   every state transition, and sends the limit to the limiter backend;
4. saves the controller state (atomically) so that a restarted agent carries
   on where it was; the commanded limit never rises faster than the
   controller's ``release_accel_mps2`` from the last one sent, so a restart
   never releases a vehicle with a jump.

Silence is handled by the controller itself (a limited episode ends
``beacon_timeout_s`` after the last beacon and after ``max_limited_s`` in any
case); a missing vehicle reading holds the last one for ``vehicle_timeout_s``,
then the agent commands no new restriction and releases gently.

The config file (every key, with its default)::

    [ivu]
    trust_roots = ["root.pub.pem"]   # road authority public keys (PEM)
    tick_s = 0.1
    secured = true                   # act only on verified (signed) beacons
    allow_compact = false            # accept unsigned compact beacons (closed test sites)
    state_dir = "ivu-state"          # controller state across restarts
    state_max_age_s = 10.0           # older saved state is not restored
    status_interval_s = 1.0
    log = "-"
    exempt = false                   # an emergency vehicle: never limited
    heading_tolerance_deg = 60.0     # beacon bearing vs vehicle heading
    vehicle_timeout_s = 1.0
    max_future_ms = 40               # verifier tolerances
    max_age_ms = 2000

    [radio]
    backend = "udp"                  # other keys go to the backend
    port = 47475

    [vehicle]
    source = "can"                   # or "fixed" (speed_kmh = ...); other keys go to it

    [limiter]
    backend = "sim"                  # or "can" (rfbump.ivu.limiter); other keys go to it:
                                     # can: interface, channel, port, hop_limit, bitrate, ...

    [controller]                     # any scalar field of IvuParams (estimator = "fit", ...)
"""

from __future__ import annotations

import dataclasses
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
from rfbump.agents.vehicle_bus import VehicleReading, VehicleSource, open_vehicle
from rfbump.backends.radio import RadioBus, RadioMessage, open_radio
from rfbump.errors import (
    AgentError,
    ConfigError,
    FrameError,
    ParameterError,
    RadioError,
    RfBumpError,
    VerificationError,
)
from rfbump.ivu import controller as ctl
from rfbump.ivu.limiter import SpeedLimiter, open_limiter
from rfbump.units import mps_to_kmh


@dataclass(frozen=True)
class IvuConfig:
    """The IVU agent's configuration (module docstring lists every key)."""

    trust_roots: tuple[pathlib.Path, ...]
    state_dir: pathlib.Path
    tick_s: float = 0.1
    secured: bool = True
    allow_compact: bool = False
    state_max_age_s: float = 10.0
    status_interval_s: float = 1.0
    log: str = "-"
    exempt: bool = False
    heading_tolerance_deg: float = 60.0
    vehicle_timeout_s: float = 1.0
    max_future_ms: int = 40
    max_age_ms: int = 2000
    radio_backend: str = "udp"
    radio_options: dict[str, Any] = field(default_factory=dict)
    vehicle_source: str = "can"
    vehicle_options: dict[str, Any] = field(default_factory=dict)
    limiter_backend: str = "sim"
    limiter_options: dict[str, Any] = field(default_factory=dict)
    controller: dict[str, Any] = field(default_factory=dict)
    source_file: str = "<config>"

    def __post_init__(self) -> None:
        checks = [
            ("ivu.tick_s", 0.01 <= self.tick_s <= 1.0, "[0.01, 1]"),
            ("ivu.state_max_age_s", 0 <= self.state_max_age_s <= 3600, "[0, 3600]"),
            ("ivu.status_interval_s", 0.05 <= self.status_interval_s <= 3600, "[0.05, 3600]"),
            ("ivu.heading_tolerance_deg", 0 <= self.heading_tolerance_deg <= 180, "[0, 180]"),
            ("ivu.vehicle_timeout_s", 0.05 <= self.vehicle_timeout_s <= 60, "[0.05, 60]"),
        ]
        for name, ok, allowed in checks:
            if not ok:
                raise ParameterError(name, getattr(self, name.split(".", 1)[1]), allowed)
        if self.secured and not self.trust_roots:
            raise ConfigError(
                "secured = true needs at least one trust root",
                file=self.source_file,
                key="ivu.trust_roots",
            )

    def controller_params(self) -> ctl.IvuParams:
        """The controller's parameters: defaults, ``[controller]`` overrides, ``secured``."""
        overrides = dict(self.controller)
        overrides.setdefault("secured", self.secured)
        known = {f.name for f in dataclasses.fields(ctl.IvuParams)}
        unknown = set(overrides) - known
        if unknown:
            raise ConfigError(
                f"unknown key(s) {sorted(unknown)}", file=self.source_file, key="controller"
            )
        try:
            return ctl.IvuParams(**overrides)
        except (ParameterError, TypeError) as exc:
            raise ConfigError(str(exc), file=self.source_file, key="controller") from exc

    @classmethod
    def from_file(cls, path: str | os.PathLike[str]) -> IvuConfig:
        """Parse ``ivu.toml``; :class:`ConfigError` naming the file and key on any problem."""
        path = pathlib.Path(path)
        file = str(path)
        data = load_toml(path)
        base = path.parent
        ivu = section(data, "ivu", file=file)
        radio = section(data, "radio", file=file)
        vehicle = section(data, "vehicle", file=file)
        limiter = section(data, "limiter", file=file)
        controller = section(data, "controller", file=file)
        no_leftovers(
            {
                k: v
                for k, v in data.items()
                if k not in ("ivu", "radio", "vehicle", "limiter", "controller")
            },
            file=file,
            where="(top level)",
        )

        def t(key: str, default: Any, kind: Any) -> Any:
            return take(ivu, key, default, kind, file=file, where="ivu")

        roots = t("trust_roots", [], list)
        if not all(isinstance(r, str) for r in roots):
            raise ConfigError("expected a list of file names", file=file, key="ivu.trust_roots")
        kwargs: dict[str, Any] = dict(
            trust_roots=tuple(resolve(base, r) for r in roots),
            state_dir=resolve(base, t("state_dir", "ivu-state", str)),
            tick_s=t("tick_s", 0.1, float),
            secured=t("secured", True, bool),
            allow_compact=t("allow_compact", False, bool),
            state_max_age_s=t("state_max_age_s", 10.0, float),
            status_interval_s=t("status_interval_s", 1.0, float),
            log=t("log", "-", str),
            exempt=t("exempt", False, bool),
            heading_tolerance_deg=t("heading_tolerance_deg", 60.0, float),
            vehicle_timeout_s=t("vehicle_timeout_s", 1.0, float),
            max_future_ms=t("max_future_ms", 40, int),
            max_age_ms=t("max_age_ms", 2000, int),
        )
        no_leftovers(ivu, file=file, where="ivu")
        if kwargs["log"] not in ("-", "stderr"):
            kwargs["log"] = str(resolve(base, kwargs["log"]))
        kwargs["radio_backend"] = take(radio, "backend", "udp", str, file=file, where="radio")
        kwargs["radio_options"] = radio
        kwargs["vehicle_source"] = take(vehicle, "source", "can", str, file=file, where="vehicle")
        kwargs["vehicle_options"] = vehicle
        kwargs["limiter_backend"] = take(limiter, "backend", "sim", str, file=file, where="limiter")
        kwargs["limiter_options"] = limiter
        kwargs["controller"] = controller
        try:
            cfg = cls(**kwargs, source_file=file)
        except ParameterError as exc:
            raise ConfigError(str(exc), file=file) from exc
        cfg.controller_params()  # validate now, with the file's name in the message
        return cfg


@dataclass
class _Heard:
    beacon: p.Beacon
    rssi_dbm: float
    time_s: float


def _angle_diff_deg(a: float, b: float) -> float:
    d = abs(a - b) % 360.0
    return min(d, 360.0 - d)


class IvuAgent:
    """The IVU daemon (see the module docstring)."""

    def __init__(
        self,
        config: IvuConfig,
        *,
        radio: RadioBus | None = None,
        vehicle: VehicleSource | None = None,
        limiter: SpeedLimiter | None = None,
        clock: Callable[[], float] = time.time,
        log: JsonLog | None = None,
        stop: StopFlag | None = None,
    ) -> None:
        self.config = config
        self.clock = clock
        self.log = log or JsonLog(config.log, component="ivu")
        self.stop = stop or StopFlag()
        self.params = config.controller_params()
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
        )
        config.state_dir.mkdir(parents=True, exist_ok=True)
        self._state_path = config.state_dir / "controller.pickle"
        self.state, self.last_limit_mps, restored = self._restore()
        self.restored = restored
        self.radio = radio if radio is not None else self._open("radio")
        self.vehicle = vehicle if vehicle is not None else self._open("vehicle")
        self.limiter = limiter if limiter is not None else self._open("limiter")
        self.counts: Counter[str] = Counter()
        self._heard: dict[int, _Heard] = {}
        self._undecoded_rssi: float | None = None
        self._last_vehicle: VehicleReading | None = None
        self.last_commands: ctl.Commands | None = None
        self.started_s = clock()
        self._last_tick_s: float | None = None
        self._next_status = self.started_s
        self._last_reject_log: dict[str, float] = {}
        self.ticks = 0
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
        except (ParameterError, TypeError) as exc:
            raise ConfigError(str(exc), file=c.source_file, key=what) from exc

    def _restore(self) -> tuple[ctl.IvuState, float, bool]:
        fresh = ctl.init_state(1, self.params)
        release = self.params.release_limit_mps
        try:
            blob = pickle.loads(self._state_path.read_bytes())
            saved_s = float(blob["saved_s"])
            last_limit = float(blob["last_limit_mps"])
            state = blob["state"]
            same_params = blob["params"] == self.params
        except FileNotFoundError:
            return fresh, release, False
        except (
            OSError,
            pickle.UnpicklingError,
            KeyError,
            TypeError,
            ValueError,
            EOFError,
            AttributeError,
        ) as exc:
            self.log.log("state_unreadable", path=str(self._state_path), error=str(exc))
            return fresh, release, False
        age = self.clock() - saved_s
        if not ctl.same_layout(state, fresh) or not same_params:
            self.log.log("state_discarded", reason="different controller version or parameters")
            return fresh, min(release, last_limit) if math.isfinite(last_limit) else release, False
        if not 0 <= age <= self.config.state_max_age_s:
            # Too old to trust the controller's picture of the road; but the limit
            # last commanded still bounds how fast we may raise it again.
            self.log.log(
                "state_discarded",
                reason=f"saved {age:.1f} s ago",
                last_limit_kmh=mps_to_kmh(last_limit),
            )
            return fresh, last_limit, False
        # The controller bounds how fast the limit may fall by the time since its last
        # tick; the outage is not braking time, so resume as if one tick had passed.
        state.last_time_s[:] = self.clock() - self.config.tick_s
        self.log.log(
            "state_restored",
            age_s=round(age, 3),
            mode=ctl.IvuMode(int(state.mode[0])).name,
            last_limit_kmh=round(mps_to_kmh(last_limit), 2),
        )
        return state, last_limit, True

    def _save(self, now_s: float) -> None:
        blob = {
            "saved_s": now_s,
            "last_limit_mps": self.last_limit_mps,
            "state": self.state,
            "params": self.params,
        }
        atomic_write_bytes_nosync(
            self._state_path, pickle.dumps(blob, protocol=pickle.HIGHEST_PROTOCOL)
        )

    # -- receiving ------------------------------------------------------------------------
    def _reject(self, reason: str, now_s: float, detail: str) -> None:
        self.counts[f"rejected:{reason}"] += 1
        last = self._last_reject_log.get(reason, -math.inf)
        if now_s - last >= 5.0:  # one log line per reason per 5 s, with the running count
            self._last_reject_log[reason] = now_s
            self.log.log(
                "frame_rejected",
                reason=reason,
                detail=detail,
                count=self.counts[f"rejected:{reason}"],
            )

    def handle(self, msg: RadioMessage) -> None:
        """Verify one received frame and remember what the controller may use."""
        now_ms = int(msg.timestamp_s * 1000)
        try:
            result = self.verifier.process(msg.data, now_ms)
        except FrameError as exc:
            self._reject(type(exc).__name__, msg.timestamp_s, str(exc))
            if not self.config.secured and math.isfinite(msg.rssi_dbm):
                self._undecoded_rssi = msg.rssi_dbm  # the paper's fallback: heard, not decoded
            return
        except (VerificationError, ParameterError) as exc:
            self._reject(type(exc).__name__, msg.timestamp_s, str(exc))
            return
        if isinstance(result, p.Certificate):
            self.counts["certificates"] += 1
            return
        if isinstance(result, p.Revocation):
            self.counts["revocations"] += 1
            self.log.log("revocation", digests=[d.hex() for d in result.digests])
            return
        beacon = result
        self.counts["beacons"] += 1
        if beacon.test_mode:
            self.counts["test_mode_beacons"] += 1
            return
        if not beacon.enabled:
            self.counts["disabled_beacons"] += 1
            return
        prev = self._heard.get(beacon.rsu_id)
        if prev is None or beacon.seq > prev.beacon.seq:
            self._heard[beacon.rsu_id] = _Heard(beacon, msg.rssi_dbm, msg.timestamp_s)

    def _pick(self) -> _Heard | None:
        if not self._heard:
            return None
        tracked = int(self.state.rsu_id[0])
        if tracked in self._heard:
            return self._heard[tracked]
        return max(
            self._heard.values(),
            key=lambda h: h.rssi_dbm if math.isfinite(h.rssi_dbm) else -math.inf,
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

    def _served(self, h: _Heard, reading: VehicleReading) -> bool:
        if h.beacon.bearing_deg is None or reading.heading_deg is None:
            return True
        return (
            _angle_diff_deg(h.beacon.bearing_deg, reading.heading_deg)
            <= self.config.heading_tolerance_deg
        )

    def _second(self, first: _Heard | None, reading: VehicleReading) -> _Heard | None:
        """The strongest frame of another RSU serving this direction (the tick's second frame)."""
        if first is None:
            return None
        others = [
            h
            for h in self._heard.values()
            if h.beacon.rsu_id != first.beacon.rsu_id
            and math.isfinite(h.rssi_dbm)
            and self._served(h, reading)
        ]
        return max(others, key=lambda h: h.rssi_dbm) if others else None

    def tick(self, now_s: float) -> ctl.Commands | None:
        """Run the controller once on what was heard since the last tick."""
        heard = self._pick()
        undecoded = self._undecoded_rssi
        reading = self._vehicle(now_s)
        second = self._second(heard, reading) if reading is not None else None
        self._heard.clear()
        self._undecoded_rssi = None
        dt = 0.0 if self._last_tick_s is None else max(0.0, now_s - self._last_tick_s)
        self._last_tick_s = now_s
        if reading is None:
            self.counts["no_vehicle_data"] += 1
            # No speed, no odometry: no new restriction; let any limit go, gently.
            target = self.params.release_limit_mps
            self._command(target, now_s, dt, int(self.state.mode[0]), False)
            return None
        served = heard is None or self._served(heard, reading)
        if heard is not None:
            b = heard.beacon
            b2 = second.beacon if second is not None else None
            inputs = ctl.TickInputs.make(
                1,
                time_s=now_s,
                speed_mps=reading.speed_mps,
                odometer_m=reading.odometer_m,
                frame_received=True,
                rssi_dbm=heard.rssi_dbm,
                zone_speed_kmh=b.zone_speed_kmh,
                zone_length_m=b.zone_length_m,
                zone_offset_m=b.zone_offset_m,
                rsu_id=b.rsu_id,
                decoded=True,
                verified=True,
                served_direction=served,
                exempt=self.config.exempt,
                rssi2_dbm=second.rssi_dbm if second is not None else math.nan,
                rsu2_id=b2.rsu_id if b2 is not None else -1,
                zone_speed2_kmh=b2.zone_speed_kmh if b2 is not None else math.nan,
                zone_length2_m=b2.zone_length_m if b2 is not None else math.nan,
                zone_offset2_m=b2.zone_offset_m if b2 is not None else math.nan,
            )
        elif undecoded is not None:
            inputs = ctl.TickInputs.make(
                1,
                time_s=now_s,
                speed_mps=reading.speed_mps,
                odometer_m=reading.odometer_m,
                frame_received=True,
                rssi_dbm=undecoded,
                decoded=False,
                verified=False,
                exempt=self.config.exempt,
            )
        else:
            inputs = ctl.TickInputs.make(
                1,
                time_s=now_s,
                speed_mps=reading.speed_mps,
                odometer_m=reading.odometer_m,
                exempt=self.config.exempt,
            )
        self.state, commands = ctl.step(self.state, inputs, self.params)
        self.last_commands = commands
        self.ticks += 1
        for tr in ctl.transitions(commands):
            self.log.log(
                "transition",
                from_state=tr.from_mode.name,
                to_state=tr.to_mode.name,
                via=[m.name for m in tr.via],
                t=round(now_s, 3),
                speed_kmh=round(mps_to_kmh(reading.speed_mps), 2),
                odometer_m=round(reading.odometer_m, 2),
                limit_kmh=round(mps_to_kmh(float(commands.limit_mps[0])), 2),
                distance_estimate_m=float(commands.distance_estimate_m[0]),
                direction=int(commands.direction[0]),
                rsu_id=int(commands.rsu_id[0]),
                fallback=bool(commands.fallback[0]),
            )
        self._command(
            float(commands.limit_mps[0]),
            now_s,
            dt,
            int(commands.state[0]),
            bool(commands.fallback[0]),
        )
        return commands

    def _command(
        self, target_mps: float, now_s: float, dt: float, state: int, fallback: bool
    ) -> None:
        """Send the limit, never raising it faster than the release ramp; read the limiter."""
        release = self.limiter.release_limit_mps
        if not math.isfinite(target_mps):
            target_mps = release
        ceiling = self.last_limit_mps + self.params.release_accel_mps2 * dt
        limit = min(target_mps, ceiling) if target_mps > self.last_limit_mps else target_mps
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
            if (
                st.fault is not None and self.ticks > 10
            ):  # the limiter needs a tick or two to answer
                self.counts[f"limiter_fault:{st.fault}"] += 1
        self._save(now_s)

    # -- status ---------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        """The agent's status (``status.json``)."""
        now = self.clock()
        c = self.last_commands
        mode = ctl.IvuMode(int(self.state.mode[0])).name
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
            "restored": self.restored,
            "ticks": self.ticks,
            "counts": dict(self.counts),
            "radio": {
                "backend": self.config.radio_backend,
                "received": self.radio.received,
                "dropped": self.radio.dropped,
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
        ctl.warm_up(self.params)  # compile before the clock starts (cached after the first run)
        self.log.log(
            "start",
            pid=os.getpid(),
            secured=self.config.secured,
            restored=self.restored,
            state=ctl.IvuMode(int(self.state.mode[0])).name,
            limiter=self.config.limiter_backend,
            radio=self.config.radio_backend,
            vehicle=self.config.vehicle_source,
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
            for part in (self.radio, self.vehicle, self.limiter):
                try:
                    part.close()
                except (RfBumpError, OSError) as exc:
                    self.log.log("close_error", part=type(part).__name__, error=str(exc))


def atomic_write_bytes_nosync(path: pathlib.Path, data: bytes) -> None:
    """Atomic replace without fsync: survives a process crash (not a power cut); cheap at 10 Hz."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


__all__ = ["IvuAgent", "IvuConfig"]
