"""The hardware-in-the-loop rig: real RSU and IVU agents, an emulated radio and vehicle.

``rfbump hil --scenario-file FILE`` starts a real RSU agent and a real IVU
agent as separate processes (``python -m rfbump rsu run`` / ``ivu run``) and
sits between them::

    RSU agent --UDP 127.0.0.1--> rig --UDP 127.0.0.1 (frame + RSSI)--> IVU agent
                                  ^                                      |
                                  |  RFB_VEHICLE_STATE (speed, odometer) |
                                  +---- CAN: python-can udp_multicast ---+
                                         hop_limit = 0 (host only)   RFB_LIMIT_CMD

Every tick (the scenario's ``dt_s``, real time) the rig

* receives the RSU's real frames and passes each through the scenario's
  channel at the emulated vehicle's position: the paper's link budget
  (Table II, free-space loss, :func:`rfbump.radio.link_budget.rx_power_dbm`),
  the yagi's front-to-back ratio behind the RSU, and log-normal shadowing of
  the scenario's ``shadowing_db`` with Gudmundson spatial correlation
  (20 m), drawn from a generator seeded with the scenario's seed; a frame
  below the receiver's sensitivity is lost. (The simulator's richer channel
  models are not used here yet: the rig reads only ``pathloss =
  "free_space"`` scenarios and says so otherwise.);
* forwards surviving frames with their RSSI to the IVU agent;
* publishes the vehicle's speed and odometer on the CAN bus, reads the IVU's
  limit commands off it, and moves the vehicle: it tracks
  ``min(desired speed, limit)`` with at most the road's friction
  deceleration :math:`\\mu g` (and the class's ``max_decel_mps2``) and
  ``max_accel_mps2`` up. The emulated vehicle-side limiter holds the last
  command for :data:`LIMITER_HOLD_S` (3 s: long enough for the IVU agent to
  restart), then lets the limit go up at ``release_accel_mps2``: it neither
  holds a dead IVU's limit for ever nor drops it at once.

Faults (for the integration tests and for demos): bursts of dropped frames,
a flood of forged frames at ``flood_factor`` times the beacon rate, a replay
of everything recorded so far, and kill -9 + restart of either agent.

At the end it prints the simulator's metrics for the run (same keys as
``rfbump simulate --json``) plus a ``hil`` section with what the rig saw.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import pathlib
import signal
import socket
import subprocess
import sys
import tempfile
import time
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rfbump import paper
from rfbump import protocol as p
from rfbump.agents.provision import provision_site
from rfbump.agents.vehicle_bus import VEHICLE_STATE_ID, encode_vehicle_state
from rfbump.backends.radio import open_radio
from rfbump.errors import AgentError, ParameterError, ScenarioError
from rfbump.radio.link_budget import rx_power_dbm
from rfbump.sim.metrics import EARLY_ZONE_M
from rfbump.units import kmh_to_mps, mps_to_kmh

CAN_GROUP = "239.74.163.2"
SHADOWING_DECORRELATION_M = 20.0
LIMITER_HOLD_S = 3.0
"""The emulated vehicle-side limiter holds the last command this long without a new one [s]."""


# ------------------------------------------------------------------------- scenario
@dataclass(frozen=True)
class HilScenario:
    """What the rig takes from a scenario file (the simulator's TOML format)."""

    name: str
    seed: int
    dt_s: float
    max_time_s: float
    rsu_id: int
    rsu_x_m: float
    rsu_lateral_m: float
    rsu_height_m: float
    zone_speed_kmh: float
    zone_length_m: float
    zone_offset_m: float
    front_to_back_db: float
    shadowing_db: float
    beacon_rate_hz: float
    speed_kmh: float
    max_decel_mps2: float
    max_accel_mps2: float
    actuator_lag_s: float
    friction: float
    ivu: dict[str, Any] = field(default_factory=dict)

    @property
    def zone_start_m(self) -> float:
        """Zone start on the road axis [m]."""
        return self.rsu_x_m + self.zone_offset_m

    @property
    def zone_end_m(self) -> float:
        """Zone end on the road axis [m]."""
        return self.zone_start_m + self.zone_length_m


_SURFACE_MU = {"dry": paper.MU, "wet": 0.4}


def _get(d: Any, key: str, default: Any, source: str) -> Any:
    if not isinstance(d, dict):
        raise ScenarioError("expected a table", file=source, key=key)
    return d.get(key, default)


def load_hil_scenario(path: str | os.PathLike[str]) -> HilScenario:
    """Read the parts of a simulator scenario the rig needs (first RSU, first flow).

    Raises
    ------
    ScenarioError
        If the file is unreadable or a value the rig needs is missing or wrong.
    """
    src = str(path)
    try:
        data = tomllib.loads(pathlib.Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise ScenarioError(f"cannot read: {exc.strerror}", file=src) from exc
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"not valid TOML: {exc}", file=src) from exc
    rsus = data.get("rsus") or [{}]
    if not isinstance(rsus, list) or not isinstance(rsus[0], dict):
        raise ScenarioError("expected [[rsus]] tables", file=src, key="rsus")
    rsu = rsus[0]
    ant = _get(rsu, "antenna", {}, src)
    chan = _get(data, "channel", {}, src)
    road = _get(data, "road", {}, src)
    traffic = _get(data, "traffic", {}, src)
    flow = _get(traffic, "forward", {}, src)
    vehicles = _get(data, "vehicles", {}, src)
    car = _get(vehicles, "car", {}, src)
    pathloss = _get(chan, "pathloss", "free_space", src)
    if pathloss != "free_space":
        raise ScenarioError(
            f"the HIL rig models free-space loss only (scenario asks for {pathloss!r})",
            file=src,
            key="channel.pathloss",
        )
    surface = _get(road, "surface", "dry", src)
    if surface not in _SURFACE_MU:
        raise ScenarioError(f"unknown surface {surface!r}", file=src, key="road.surface")
    ivu = data.get("ivu", {})
    try:
        sc = HilScenario(
            name=str(data.get("name", pathlib.Path(path).stem)),
            seed=int(data.get("seed", 1)),
            dt_s=float(data.get("dt_s", 0.1)),
            max_time_s=float(data.get("max_time_s", 300.0)),
            rsu_id=int(rsu.get("id", 1)),
            rsu_x_m=float(rsu.get("x_m", 800.0)),
            rsu_lateral_m=float(rsu.get("lateral_m", 0.0)),
            rsu_height_m=float(rsu.get("height_m", 1.5)),
            zone_speed_kmh=float(rsu.get("zone_speed_kmh", paper.BUMP_SPEED_KMH)),
            zone_length_m=float(rsu.get("zone_length_m", paper.ZONE_LENGTH_M)),
            zone_offset_m=float(rsu.get("zone_offset_m", paper.RSU_BEFORE_BUMP_M)),
            front_to_back_db=float(ant.get("front_to_back_db", 0.0)),
            shadowing_db=float(chan.get("shadowing_db", 0.0)),
            beacon_rate_hz=float(chan.get("beacon_rate_hz", 10.0)),
            speed_kmh=float(flow.get("speed_kmh", paper.MAX_SPEED_KMH)),
            max_decel_mps2=float(car.get("max_decel_mps2", 9.0)),
            max_accel_mps2=float(car.get("max_accel_mps2", 2.0)),
            actuator_lag_s=float(car.get("actuator_lag_s", 0.2)),
            friction=_SURFACE_MU[surface],
            ivu=dict(ivu) if isinstance(ivu, dict) else {},
        )
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"a value has the wrong type: {exc}", file=src) from exc
    if not 0.01 <= sc.dt_s <= 0.5:
        raise ScenarioError(
            f"dt_s = {sc.dt_s} (the rig ticks in real time: 0.01 .. 0.5 s)", file=src
        )
    return sc


# --------------------------------------------------------------------------- faults
@dataclass(frozen=True)
class Faults:
    """Faults the rig injects (times in seconds from the start of the run)."""

    drop_bursts: tuple[tuple[float, float], ...] = ()
    flood_factor: float = 0.0
    replay_at_s: float | None = None
    restart_rsu_at_s: float | None = None
    restart_ivu_at_s: float | None = None
    restart_ivu_below_kmh: float | None = None
    restart_gap_s: float = 1.0

    def dropping(self, t_s: float) -> bool:
        """Whether frames are being dropped at ``t_s``."""
        return any(a <= t_s < a + d for a, d in self.drop_bursts)


# --------------------------------------------------------------------------- agents
def _free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


class _Agent:
    """One agent process with its log file."""

    def __init__(self, name: str, config: pathlib.Path, log: pathlib.Path) -> None:
        self.name = name
        self.config = config
        self.log_path = log
        self.proc: subprocess.Popen[bytes] | None = None
        self.starts = 0

    def start(self) -> None:
        with self.log_path.open("ab") as out:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "rfbump", self.name, "run", "--config", str(self.config)],
                stdout=out,
                stderr=subprocess.STDOUT,
                env={**os.environ, "PYTHONUNBUFFERED": "1"},
            )
        self.starts += 1

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def kill(self) -> None:
        """SIGKILL: a crash, no goodbye."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)

    def stop(self) -> int | None:
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        return self.proc.returncode

    def events(self) -> list[dict[str, Any]]:
        out = []
        for line in self.log_path.read_text(encoding="utf-8", errors="replace").splitlines():
            if line.startswith("{"):
                with contextlib.suppress(ValueError):
                    out.append(json.loads(line))
        return out


def write_site(work: pathlib.Path, sc: HilScenario) -> dict[str, Any]:
    """Provision keys and write the RSU's and IVU's configs for this run; return the ports."""
    keys = provision_site(work / "keys", rsu_id=sc.rsu_id)
    ports = {"rig": _free_port(), "ivu": _free_port(), "can": _free_port()}
    (work / "settings.toml").write_text(
        f"version = 1\nzone_speed_kmh = {sc.zone_speed_kmh}\nzone_length_m = {sc.zone_length_m}\n"
        f"zone_offset_m = {sc.zone_offset_m}\n",
        encoding="utf-8",
    )
    (work / "rsu.toml").write_text(
        "[rsu]\n"
        f"rsu_id = {sc.rsu_id}\n"
        f'key_file = "{keys.rsu_key}"\ncertificate_file = "{keys.rsu_certificate}"\n'
        f'state_dir = "{work / "rsu-state"}"\nsettings_file = "{work / "settings.toml"}"\n'
        f"beacon_rate_hz = {sc.beacon_rate_hz}\ntelemetry_interval_s = 5.0\n"
        f'\n[radio]\nbackend = "udp"\naddress = "127.0.0.1"\nport = {ports["rig"]}\n',
        encoding="utf-8",
    )
    ctl_lines = []
    for k, v in sc.ivu.items():
        if isinstance(v, bool):
            ctl_lines.append(f"{k} = {'true' if v else 'false'}")
        elif isinstance(v, int | float):
            ctl_lines.append(f"{k} = {v!r}")
        elif isinstance(v, str):
            ctl_lines.append(f"{k} = {json.dumps(v)}")
    bus = (
        f'interface = "udp_multicast"\nchannel = "{CAN_GROUP}"\n'
        f"port = {ports['can']}\nhop_limit = 0\n"
    )
    (work / "ivu.toml").write_text(
        "[ivu]\n"
        f'trust_roots = ["{keys.root_public}"]\nstate_dir = "{work / "ivu-state"}"\n'
        f"tick_s = {sc.dt_s}\n"
        f'\n[radio]\nbackend = "udp"\nbind_address = "127.0.0.1"\nport = {ports["ivu"]}\n'
        f'\n[vehicle]\nsource = "can"\n{bus}'
        f'\n[limiter]\nbackend = "can"\n{bus}'
        "\n[controller]\n" + "\n".join(ctl_lines) + "\n",
        encoding="utf-8",
    )
    return {"ports": ports, "keys": keys}


# ------------------------------------------------------------------------------ rig
@dataclass
class Trace:
    """Per-tick record of the run (arrays after :meth:`freeze`)."""

    t_s: list[float] = field(default_factory=list)
    x_m: list[float] = field(default_factory=list)
    v_mps: list[float] = field(default_factory=list)
    limit_mps: list[float] = field(default_factory=list)
    accel_mps2: list[float] = field(default_factory=list)


def _forged_frame(rng: np.random.Generator, attacker: p.Signer) -> bytes:
    """A correctly signed beacon under the attacker's own certificate (an untrusted root)
    asking for a longer, shifted zone; or, now and then, the attacker's certificate frame."""
    if rng.random() < 0.1:
        return attacker.certificate_frame()
    now_ms = int(time.time() * 1000)
    fake = p.Beacon(
        rsu_id=attacker.certificate.rsu_id,
        seq=int(rng.integers(0, 2**31)),
        time_ms=now_ms,
        zone_speed_kmh=6.0,
        zone_length_m=200.0,
        zone_offset_m=float(rng.integers(-500, 500)),
        valid_until_ms=now_ms + 60_000,
    )
    return attacker.sign_beacon(fake)


def _forge_with_genuine_digest(rng: np.random.Generator, frame: bytes) -> bytes:
    """Flip bits in the signature of a genuine frame and raise its seq: a forgery that
    claims the genuine certificate (costs the IVU one signature check to refuse)."""
    b = bytearray(frame)
    # body: rsu_id @3..6, seq @7..10; signature @37..100; CRC last 2 bytes
    seq = int.from_bytes(b[7:11], "big")
    b[7:11] = ((seq + int(rng.integers(1, 1000))) % 2**32).to_bytes(4, "big")
    b[40] ^= 0x5A
    crc = p.crc16_ccitt_false(bytes(b[:-2]))
    b[-2:] = crc.to_bytes(2, "big")
    return bytes(b)


class Rig:
    """One HIL run (see the module docstring)."""

    def __init__(
        self,
        scenario: HilScenario,
        work: pathlib.Path,
        *,
        start_before_rsu_m: float | None = None,
        faults: Faults | None = None,
        max_time_s: float | None = None,
        ivu_params: str = "scenario",
    ) -> None:
        if ivu_params not in ("scenario", "default"):
            raise ParameterError("ivu_params", ivu_params, "scenario | default")
        if ivu_params == "default":
            scenario = dataclasses.replace(scenario, ivu={})
        self.ivu_params = ivu_params
        self.sc = scenario
        self.work = work = work.resolve()
        self.faults = faults or Faults()
        self.site = write_site(work, scenario)
        self.rsu = _Agent("rsu", work / "rsu.toml", work / "rsu.log")
        self.ivu = _Agent("ivu", work / "ivu.toml", work / "ivu.log")
        self.x0_m = 0.0 if start_before_rsu_m is None else scenario.rsu_x_m - start_before_rsu_m
        if self.x0_m < 0:
            raise ParameterError("start_before_rsu_m", start_before_rsu_m, f"<= {scenario.rsu_x_m}")
        self.max_time_s = min(scenario.max_time_s, max_time_s or scenario.max_time_s)
        self.rng = np.random.default_rng(scenario.seed)
        self.trace = Trace()
        self.counts: dict[str, int] = {
            "frames_from_rsu": 0,
            "forwarded": 0,
            "lost_channel": 0,
            "dropped_burst": 0,
            "forged_sent": 0,
            "replayed_sent": 0,
            "limit_commands": 0,
            "bad_limit_commands": 0,
            "limiter_timeouts": 0,
        }
        self.recording: list[bytes] = []
        self.kills: dict[str, dict[str, float]] = {}
        attacker_key = p.generate_private_key()
        now = int(time.time())
        attacker_cert = p.issue_certificate(
            attacker_key,
            rsu_id=scenario.rsu_id,
            rsu_public_key=attacker_key,
            not_before_s=now - 60,
            not_after_s=now + 86400,
            permissions=p.Permissions(0.0, 500.0),
        )
        self.attacker = p.Signer(attacker_key, attacker_cert)

    # -- channel --------------------------------------------------------------------------
    def _rssi_dbm(self, x_m: float, shadow_db: float) -> float:
        sc = self.sc
        dx = sc.rsu_x_m - x_m
        d = math.sqrt(dx * dx + sc.rsu_lateral_m**2 + (sc.rsu_height_m - 1.5) ** 2)
        rssi = float(rx_power_dbm(max(d, 1.0)))
        if dx < 0:  # behind the yagi
            rssi -= sc.front_to_back_db
        return rssi + shadow_db

    # -- run ------------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Run the scenario in real time; return the metrics (simulator keys + ``hil``)."""
        import can

        sc, f = self.sc, self.faults
        ports = self.site["ports"]
        # Compile the IVU's controller kernel into Numba's on-disk cache once,
        # here, so that the agent (and a restarted one) starts in about a
        # second instead of compiling against the rig's real-time clock.
        from rfbump.ivu.controller import warm_up

        warm_up()
        rx = open_radio("udp", port=ports["rig"], listen=True)
        tx = open_radio("udp", port=ports["ivu"], listen=False)
        from rfbump.backends.can_limiter import CMD_ID, LimiterEcu
        from rfbump.ivu.limiter import SimLimiter

        bus = can.Bus(interface="udp_multicast", channel=CAN_GROUP, port=ports["can"], hop_limit=0)
        # The vehicle's limiter ECU (the IVU issue's model) on its own connection to the bus.
        ecu = LimiterEcu(
            interface="udp_multicast",
            channel=CAN_GROUP,
            port=ports["can"],
            hop_limit=0,
            model=SimLimiter(
                lag_s=sc.actuator_lag_s,
                timeout_s=LIMITER_HOLD_S,
                max_decel_mps2=min(sc.max_decel_mps2, 15.0),
            ),
        )
        self.rsu.start()
        self.ivu.start()
        desired = kmh_to_mps(sc.speed_kmh)
        decel_cap = min(sc.max_decel_mps2, sc.friction * paper.G_MPS2)
        x, v = self.x0_m, desired
        limit = kmh_to_mps(paper.MAX_SPEED_KMH)
        shadow = float(self.rng.normal(0.0, sc.shadowing_db)) if sc.shadowing_db > 0 else 0.0
        last_frame: bytes | None = None
        flood_credit = 0.0
        replay_done = False
        restarted = {"rsu": False, "ivu": False}
        pending_restart: dict[str, float] = {}
        t0 = time.monotonic()
        next_tick = t0
        released_since: float | None = None
        try:
            # Let both agents come up (imports, key loading) before the vehicle moves.
            self._wait_ready(bus, rx, CMD_ID)
            t0 = time.monotonic()
            next_tick = t0
            while True:
                now = time.monotonic()
                t = now - t0
                if t > self.max_time_s:
                    break
                # -- faults: restarts
                for name, at in (("rsu", f.restart_rsu_at_s), ("ivu", f.restart_ivu_at_s)):
                    agent = self.rsu if name == "rsu" else self.ivu
                    due = at is not None and t >= at
                    if name == "ivu" and f.restart_ivu_below_kmh is not None:
                        due = due or mps_to_kmh(limit) < f.restart_ivu_below_kmh
                    if due and not restarted[name]:
                        agent.kill()
                        restarted[name] = True
                        self.kills[name] = {
                            "t_s": t,
                            "x_m": x,
                            "speed_kmh": mps_to_kmh(v),
                            "limit_kmh": mps_to_kmh(limit),
                        }
                        pending_restart[name] = t + f.restart_gap_s
                    if name in pending_restart and t >= pending_restart[name]:
                        agent.start()
                        del pending_restart[name]
                # -- radio: RSU -> channel -> IVU
                while True:
                    msg = rx.recv(timeout_s=0.0)
                    if msg is None:
                        break
                    self.counts["frames_from_rsu"] += 1
                    self.recording.append(msg.data)
                    if len(msg.data) == p.SECURED_BEACON_BYTES:
                        last_frame = msg.data
                    if f.dropping(t):
                        self.counts["dropped_burst"] += 1
                        continue
                    rssi = self._rssi_dbm(x, shadow)
                    if rssi < paper.RX_SENSITIVITY_DBM:
                        self.counts["lost_channel"] += 1
                        continue
                    tx.send(msg.data, rssi_dbm=rssi)
                    self.counts["forwarded"] += 1
                # -- faults: flood and replay (at the vehicle, strong signal)
                if f.flood_factor > 0:
                    flood_credit += f.flood_factor * sc.beacon_rate_hz * sc.dt_s
                    while flood_credit >= 1.0:
                        flood_credit -= 1.0
                        if last_frame is not None and self.rng.random() < 0.5:
                            frame = _forge_with_genuine_digest(self.rng, last_frame)
                        else:
                            frame = _forged_frame(self.rng, self.attacker)
                        tx.send(frame, rssi_dbm=-35.0)
                        self.counts["forged_sent"] += 1
                if f.replay_at_s is not None and not replay_done and t >= f.replay_at_s:
                    for frame in list(self.recording):
                        tx.send(frame, rssi_dbm=-35.0)
                        self.counts["replayed_sent"] += 1
                    replay_done = True
                # -- CAN: the limiter ECU takes the IVU's commands and reports its limit
                rejected_before = ecu.rejected
                accepted_before = ecu.accepted
                st = ecu.poll(t)
                self.counts["limit_commands"] += ecu.accepted - accepted_before
                self.counts["bad_limit_commands"] += ecu.rejected - rejected_before
                if st.fault == "timeout":
                    self.counts["limiter_timeouts"] += 1
                limit = st.limit_mps
                # -- vehicle
                target = min(desired, limit)
                if v > target:
                    a = -min(decel_cap, (v - target) / sc.dt_s)
                else:
                    a = min(sc.max_accel_mps2, (target - v) / sc.dt_s)
                v = max(0.0, v + a * sc.dt_s)
                x += v * sc.dt_s
                self.trace.t_s.append(t)
                self.trace.x_m.append(x)
                self.trace.v_mps.append(v)
                self.trace.limit_mps.append(limit)
                self.trace.accel_mps2.append(a)
                bus.send(
                    can.Message(
                        arbitration_id=VEHICLE_STATE_ID,
                        is_extended_id=False,
                        data=encode_vehicle_state(v, x - self.x0_m, 90.0),
                    )
                )
                if sc.shadowing_db > 0:
                    rho = math.exp(-v * sc.dt_s / SHADOWING_DECORRELATION_M)
                    shadow = rho * shadow + math.sqrt(1 - rho * rho) * float(
                        self.rng.normal(0.0, sc.shadowing_db)
                    )
                # -- end: past the zone and released (or far past it)
                if x > sc.zone_end_m and limit >= desired - 0.05:
                    released_since = t if released_since is None else released_since
                    if t - released_since > 1.0:
                        break
                if x > sc.zone_end_m + 400.0:
                    break
                next_tick += sc.dt_s
                time.sleep(max(0.0, next_tick - time.monotonic()))
        finally:
            codes = {"rsu": self.rsu.stop(), "ivu": self.ivu.stop()}
            rx.close()
            tx.close()
            bus.shutdown()
            ecu.close()
        return self._metrics(codes, restarted)

    def _wait_ready(self, bus: Any, rx: Any, cmd_id: int, timeout_s: float = 30.0) -> None:
        """Until the RSU sends frames and the IVU answers on CAN (it commands every tick)."""
        import can

        deadline = time.monotonic() + timeout_s
        rsu_ok = ivu_ok = False
        while time.monotonic() < deadline and not (rsu_ok and ivu_ok):
            if rx.recv(timeout_s=0.05) is not None:
                rsu_ok = True
            bus.send(
                can.Message(
                    arbitration_id=VEHICLE_STATE_ID,
                    is_extended_id=False,
                    data=encode_vehicle_state(0.0, 0.0, 90.0),
                )
            )
            m = bus.recv(timeout=0.05)
            if m is not None and m.arbitration_id == cmd_id:
                ivu_ok = True
            for agent in (self.rsu, self.ivu):
                if not agent.alive():
                    tail = agent.log_path.read_text(errors="replace")[-2000:]
                    raise AgentError(f"the {agent.name} agent exited during start-up:\n{tail}")
        if not (rsu_ok and ivu_ok):
            raise AgentError(f"agents not ready after {timeout_s} s (rsu {rsu_ok}, ivu {ivu_ok})")

    # -- metrics --------------------------------------------------------------------------
    def _metrics(self, codes: dict[str, int | None], restarted: dict[str, bool]) -> dict[str, Any]:
        sc = self.sc
        tr = self.trace
        t = np.asarray(tr.t_s)
        x = np.asarray(tr.x_m)
        v = np.asarray(tr.v_mps)
        lim = np.asarray(tr.limit_mps)
        acc = np.asarray(tr.accel_mps2)
        desired = kmh_to_mps(sc.speed_kmh)
        in_zone = (x >= sc.zone_start_m) & (x <= sc.zone_end_m)
        crossed = bool(x.size and x.max() >= sc.zone_start_m)
        i_zone = int(np.argmax(x >= sc.zone_start_m)) if crossed else -1
        speed_at_zone = float(mps_to_kmh(v[i_zone])) if crossed else math.nan
        vmax_zone = float(mps_to_kmh(v[in_zone].max())) if in_zone.any() else math.nan
        braking = np.flatnonzero(lim < desired - 0.5)
        trig_x = float(x[braking[0]]) if braking.size else math.nan
        u, vz = desired, kmh_to_mps(sc.zone_speed_kmh)
        latest_brake_x = sc.zone_start_m - (u * u - vz * vz) / (2 * sc.friction * paper.G_MPS2)
        trigger_error = latest_brake_x - trig_x if braking.size else math.nan
        false_braking = int(braking.size > 0 and trig_x > sc.zone_end_m)
        never_released = bool(lim.size and lim[-1] < desired - 0.05)
        jerk = np.abs(np.diff(acc)) / sc.dt_s if acc.size > 1 else np.zeros(0)
        # Rate of rise of the limit over 1 s windows (ticks jitter by a few ms in real time).
        k = max(1, round(1.0 / sc.dt_s))
        if lim.size > k:
            window = (lim[k:] - lim[:-k]) / (t[k:] - t[:-k])
            rises = window[x[k:] < sc.zone_end_m]
        else:
            rises = np.zeros(0)
        max_rise = float(rises.max()) if rises.size else 0.0
        exited = bool(x.size and x[-1] > sc.zone_end_m)
        path = (x[-1] - self.x0_m) if x.size else 0.0
        lost = (t[-1] + sc.dt_s - path / desired) if x.size else math.nan
        ivu_events = self.ivu.events()
        rsu_events = self.rsu.events()
        final_state = next(
            (e["to_state"] for e in reversed(ivu_events) if e.get("event") == "transition"),
            "LISTENING",
        )
        # Where the IVU believed the zone started, as the simulator measures it:
        # the true distance left to the zone when the IVU first enters ZONE
        # (positive: it holds the zone speed that far too early).
        zone_entries = [
            e
            for e in ivu_events
            if e.get("event") == "transition"
            and (e.get("to_state") == "ZONE" or "ZONE" in e.get("via", []))
        ]
        ivu_zone_err = (
            sc.zone_start_m - (self.x0_m + float(zone_entries[0]["odometer_m"]))
            if zone_entries
            else math.nan
        )
        stops = [e for e in ivu_events if e.get("event") == "stop"]
        ivu_counts: dict[str, int] = {}
        for e in stops:
            for k, val in e.get("counts", {}).items():
                ivu_counts[k] = ivu_counts.get(k, 0) + int(val)
        zone_ok = crossed and speed_at_zone <= sc.zone_speed_kmh + 1e-6

        def pct(values: list[float]) -> dict[str, float | None]:
            arr = np.asarray([x for x in values if math.isfinite(x)], dtype=np.float64)
            if not arr.size:
                return {"p50": None, "p95": None, "max": None, "min": None, "mean": None}
            return {
                "p50": float(np.percentile(arr, 50)),
                "p95": float(np.percentile(arr, 95)),
                "max": float(arr.max()),
                "min": float(arr.min()),
                "mean": float(arr.mean()),
            }

        return {
            "scenario": sc.name,
            "seed": sc.seed,
            "vehicles": 1,
            "served_approaches": 1,
            "zone_crossings": int(crossed),
            "approaches_not_reaching_zone": int(not crossed),
            "speed_at_zone_kmh": pct([speed_at_zone]),
            "max_speed_in_zone_kmh": pct([vmax_zone]),
            "share_at_or_below_zone_speed": float(zone_ok) if crossed else None,
            "share_at_or_below_12kmh": float(speed_at_zone <= paper.BUMP_SPEED_MAX_KMH + 1e-6)
            if crossed
            else None,
            "over_12kmh": int(crossed and speed_at_zone > paper.BUMP_SPEED_MAX_KMH + 1e-6),
            "false_brakings": false_braking,
            "false_brakings_by_cause": {
                "departing": false_braking,
                "other_carriageway": 0,
                "no_rsu": 0,
            },
            "vehicles_with_false_braking": false_braking,
            "never_released": int(never_released),
            "still_on_road": int(not exited),
            "max_decel_mps2": float(-acc.min()) if acc.size else 0.0,
            "max_demanded_decel_mps2": float(np.max(-np.diff(lim)) / sc.dt_s)
            if lim.size > 1
            else 0.0,
            "decel_limit_mps2": sc.friction * paper.G_MPS2,
            "decel_within_limit": bool(
                not acc.size or -acc.min() <= sc.friction * paper.G_MPS2 + 1e-9
            ),
            "jerk_mps3": pct([float(jerk.max())] if jerk.size else []),
            "collisions": 0,
            "trigger_error_m": pct([trigger_error]),
            "late_triggers": int(braking.size > 0 and trigger_error < 0),
            "approaches_without_trigger": int(braking.size == 0),
            "ranging_error_m": {"samples": 0, "p50": None, "p95": None},
            "ivu_zone_start_error_m": pct([ivu_zone_err]),
            "early_zone_holds": int(math.isfinite(ivu_zone_err) and ivu_zone_err > EARLY_ZONE_M),
            "time_lost_s": pct([lost] if exited else []),
            "physical_bump_time_lost_s": pct([]),
            "final_ivu_states": {final_state: 1},
            "steps": len(tr.t_s),
            "vehicle_rsu_steps": len(tr.t_s),
            "hil": {
                "real_time": True,
                "ivu_params": self.ivu_params,
                "max_limit_rise_before_zone_end_mps2": max_rise,
                "duration_s": float(t[-1]) if t.size else 0.0,
                "start_x_m": self.x0_m,
                "channel": "Table II link budget (free space) + seeded log-normal shadowing "
                f"(sigma {sc.shadowing_db} dB, 20 m decorrelation)",
                "rig": dict(self.counts),
                "ivu_frames": ivu_counts,
                "ivu_transitions": [
                    (e["from_state"], e["to_state"])
                    for e in ivu_events
                    if e.get("event") == "transition"
                ],
                "ivu_restored": any(e.get("event") == "state_restored" for e in ivu_events),
                "rsu_starts": self.rsu.starts,
                "ivu_starts": self.ivu.starts,
                "kills": self.kills,
                "rsu_restarted": restarted["rsu"],
                "ivu_restarted": restarted["ivu"],
                "rsu_seq_restarts": [
                    e.get("next_seq") for e in rsu_events if e.get("event") == "start"
                ],
                "exit_codes": codes,
                "work_dir": str(self.work),
            },
        }

    def trace_arrays(self) -> dict[str, np.ndarray]:
        """The per-tick trace as arrays."""
        return {
            k: np.asarray(getattr(self.trace, k))
            for k in ("t_s", "x_m", "v_mps", "limit_mps", "accel_mps2")
        }


@contextlib.contextmanager
def work_dir(keep: str | None) -> Iterator[pathlib.Path]:
    """A directory for the run's keys, configs, state and logs (kept if ``keep`` is given)."""
    if keep:
        d = pathlib.Path(keep)
        d.mkdir(parents=True, exist_ok=True)
        yield d
        return
    with tempfile.TemporaryDirectory(prefix="rfbump-hil-") as tmp:
        yield pathlib.Path(tmp)


def run_hil(
    scenario_file: str | os.PathLike[str],
    *,
    start_before_rsu_m: float | None = None,
    faults: Faults | None = None,
    keep: str | None = None,
    max_time_s: float | None = None,
    ivu_params: str = "scenario",
) -> dict[str, Any]:
    """Run the rig on a scenario file; return the metrics.

    ``ivu_params = "default"`` runs the IVU with the controller's defaults
    instead of the scenario's ``[ivu]`` table.
    """
    sc = load_hil_scenario(scenario_file)
    with work_dir(keep) as work:
        rig = Rig(
            sc,
            work,
            start_before_rsu_m=start_before_rsu_m,
            faults=faults,
            max_time_s=max_time_s,
            ivu_params=ivu_params,
        )
        result = rig.run()
        if keep:
            arrays: dict[str, Any] = rig.trace_arrays()
            np.savez(work / "trace.npz", **arrays)
        return result


__all__ = ["Faults", "HilScenario", "Rig", "load_hil_scenario", "run_hil"]
