"""One HIL run: the real agents, the emulated channel and vehicle, in real time.

See :mod:`rfbump.hil` for the picture. :class:`Rig` owns the run's processes
and sockets; :meth:`Rig.run` steps every :data:`SUBSTEP_S` (a whole fraction
of the scenario's ``dt_s``) in real time until the vehicle leaves the road
(or the time is up), one :meth:`Rig._tick` a step.
"""

from __future__ import annotations

import contextlib
import math
import os
import pathlib
import tempfile
import time
from collections.abc import Iterator
from typing import Any

import numpy as np

from rfbump import protocol as p
from rfbump.backends.radio import open_radio
from rfbump.backends.vehicle_bus import VEHICLE_STATE_ID, encode_vehicle_state
from rfbump.errors import AgentError, FrameError, ParameterError
from rfbump.sim import engine, sensors
from rfbump.units import kmh_to_mps, mps_to_kmh

from . import faults as fl
from .agents import AgentProcess
from .channel import Link, marker_link, rsu_link
from .gnss import GpsdFeed
from .metrics import (
    Trace,
    early_zone_hold,
    max_limit_rise_mps2,
    pct,
    vehicle_metrics,
    zone_mode_entry_m,
    zone_start_error_m,
)
from .site import CAN_GROUP, HilSite, check_same_controller, hil_site, write_site
from .vehicle import Vehicle

LIMITER_HOLD_S = 5.0
"""The emulated vehicle-side limiter holds the last command this long without a new one [s].

Long enough for a killed IVU agent to start again: the rebuilt agent takes
some 3.5 s here (imports 0.8 s, its site table read from the survey file
twice at 0.9 s each, the controller's compiled code loaded 0.5 s), more
than the 3 s the rig allowed before."""
STRONG_RSSI_DBM = -35.0
"""RSSI of the faults' frames: an attacker next to the vehicle [dBm]."""
SUBSTEP_S = 0.025
"""The rig's own step [s]: the vehicle moves, CAN is read and written this often."""

_COUNTS = (
    "frames_from_rsu", "forwarded", "lost_channel", "undecoded", "dropped_burst",
    "marker_frames_from_rsu", "marker_forwarded", "marker_lost_channel", "forged_sent",
    "replayed_sent", "limit_commands", "bad_limit_commands", "limiter_timeouts", "nmea_epochs",
)  # fmt: skip


class Rig:
    """One HIL run (see :mod:`rfbump.hil`).

    Parameters
    ----------
    site
        The scenario's RSU, lane and vehicle (:func:`rfbump.hil.site.hil_site`).
    work
        Directory for keys, configs, state and logs.
    start_before_rsu_m
        Start the vehicle this far before the RSU [m] (default: the road's start).
    faults
        What to inject.
    max_time_s
        Stop after this long (default: the scenario's ``max_time_s``) [s].
    ivu_params
        ``scenario``: the simulator's IVU parameters; ``default``: the controller's.
    gnss
        Feed the IVU's GNSS through a real gpsd (``positioning = "gnss"`` implies it).
    ivu_tick_s
        The IVU agent's tick [s] (default: the scenario's ``dt_s``).
    """

    def __init__(
        self,
        site: HilSite,
        work: pathlib.Path,
        *,
        start_before_rsu_m: float | None = None,
        faults: fl.Faults | None = None,
        max_time_s: float | None = None,
        ivu_params: str = "scenario",
        gnss: bool | None = None,
        ivu_tick_s: float | None = None,
    ) -> None:
        sc = site.scenario
        self.site = site
        self.sc = sc
        self.ivu_params = ivu_params
        self.work = work = work.resolve()
        self.faults = faults or fl.Faults()
        rsu_x = site.rsu.tx.x_m
        self.x0_m = 0.0 if start_before_rsu_m is None else rsu_x - start_before_rsu_m
        if self.x0_m < 0:
            raise ParameterError("start_before_rsu_m", start_before_rsu_m, f"<= {rsu_x}")
        self.max_time_s = min(sc.max_time_s, max_time_s or sc.max_time_s)
        self.rng = np.random.default_rng(sc.seed)
        # The keyed draws of the simulator's vehicle 0: its odometer's scale and its
        # GNSS receiver's errors are the rig's vehicle's.
        self.base_seed = engine.base_seed(sc)
        scale = np.zeros(1)
        sensors.odometer_scale(np.zeros(1, dtype=np.int64), self.base_seed,
                               sc.odometer_scale_sd, scale)  # fmt: skip
        use_gnss = site.positioning == "gnss" if gnss is None else gnss
        self.gps = GpsdFeed(work, site, self.base_seed) if use_gnss else None
        self.files = write_site(
            work,
            site,
            ivu_params=ivu_params,
            gpsd_port=None if self.gps is None else self.gps.port,
            ivu_tick_s=ivu_tick_s,
        )
        self.ivu_tick_s = ivu_tick_s or sc.dt_s
        check_same_controller(work, self.files)
        self.rsu = AgentProcess("rsu", work / "rsu.toml", work / "rsu.log")
        self.ivu = AgentProcess("ivu", work / "ivu.toml", work / "ivu.log")
        self.link: Link = rsu_link(sc, site.rsu, site.lane_y_m, self.rng)
        self.mlink: Link | None = (
            marker_link(sc, site.rsu, site.lane_y_m, self.rng) if site.uses_marker else None
        )
        # The group's lead marker: its own transmitter, so its own link.
        self.mlead: Link | None = (
            marker_link(sc, site.rsu, site.lane_y_m, self.rng, lead=True)
            if site.uses_marker_lead
            else None
        )
        self.trace = Trace()
        self.counts: dict[str, int] = dict.fromkeys(_COUNTS, 0)
        self.recording: list[bytes] = []
        self.kills: dict[str, dict[str, float]] = {}
        self.restarted = {"rsu": False, "ivu": False}
        self._pending_restart: dict[str, float] = {}
        self.attacker = fl.attacker(site.rsu.rsu_id)
        # The emulated vehicle, stepped every h_s (a whole fraction of the scenario's tick).
        self.h_s = sc.dt_s / max(1, round(sc.dt_s / SUBSTEP_S))
        self.desired_mps = kmh_to_mps(site.speed_kmh)
        self.car = Vehicle(
            site.vehicle, self.x0_m, self.desired_mps, sc.friction, sc.limiter_tau_s, sc.idm,
            odometer_scale=float(scale[0]),
        )  # fmt: skip
        self.limit = kmh_to_mps(sc.release_speed_kmh)
        self._last_frame: bytes | None = None
        self._flood_credit = 0.0
        self._replay_done = False

    # -- i/o ------------------------------------------------------------------------------
    def _open(self) -> None:
        import can

        from rfbump.backends.can_limiter import LimiterEcu
        from rfbump.ivu.limiter import SimLimiter

        ports = self.files.ports
        self.rx = open_radio("udp", port=ports["rig"], listen=True)
        self.mrx = open_radio("udp", port=ports["marker"], listen=True) if self.mlink else None
        self.tx = open_radio("udp", port=ports["ivu"], listen=False)
        self.bus = can.Bus(
            interface="udp_multicast", channel=CAN_GROUP, port=ports["can"], hop_limit=0
        )
        # The vehicle's limiter ECU on its own connection to the bus.
        self.ecu = LimiterEcu(
            interface="udp_multicast",
            channel=CAN_GROUP,
            port=ports["can"],
            hop_limit=0,
            # The limit acts through the vehicle's own limiter lag (rfbump.hil.vehicle).
            model=SimLimiter(
                lag_s=0.0,
                timeout_s=LIMITER_HOLD_S,
                max_decel_mps2=min(self.site.vehicle.max_decel_mps2, 15.0),
            ),
        )

    def _close(self) -> dict[str, int | None]:
        codes = {"rsu": self.rsu.stop(), "ivu": self.ivu.stop()}
        for part in (self.rx, self.mrx, self.tx, self.ecu):
            if part is not None:
                part.close()
        self.bus.shutdown()
        if self.gps is not None:
            self.gps.stop()
        return codes

    def _send_vehicle_state(self, v: float, odometer_m: float) -> None:
        import can

        data = encode_vehicle_state(v, odometer_m, self.site.heading_deg)
        self.bus.send(can.Message(arbitration_id=VEHICLE_STATE_ID, is_extended_id=False, data=data))

    # -- run ------------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Run the scenario in real time; return the metrics (simulator keys + ``hil``)."""
        # Compile the controller into Numba's on-disk cache once, here, so that the
        # agent (and a restarted one) starts in about a second.
        from rfbump.agents.ivu_agent import compile_controller

        compile_controller(self.files.params)
        self._open()
        codes: dict[str, int | None] = {}
        try:
            if self.gps is not None:
                self.gps.start()
            self.rsu.start()
            self.ivu.start()
            self._wait_ready()
            t0 = time.monotonic()
            next_tick = t0
            while True:
                t = time.monotonic() - t0
                if t > self.max_time_s or not self._tick(t):
                    break
                next_tick += self.h_s
                time.sleep(max(0.0, next_tick - time.monotonic()))
        finally:
            codes = self._close()
        return self._metrics(codes)

    def _tick(self, t: float) -> bool:
        """One step at ``t`` [s]; False once the vehicle has left the road."""
        self._restarts(t)
        self._radio(t)
        self._inject(t)
        x_old = self.car.x_m
        self._drive(t)
        gps = self.gps
        if gps is not None and gps.step(t, self.h_s, x_old, self.car.x_m, self.car.v_mps):
            self.counts["nmea_epochs"] += 1
        return self.car.x_m < self.sc.road_length_m

    def _restarts(self, t: float) -> None:
        """kill -9 an agent when its fault is due; start it again after the gap."""
        f = self.faults
        for name, at in (("rsu", f.restart_rsu_at_s), ("ivu", f.restart_ivu_at_s)):
            agent = self.rsu if name == "rsu" else self.ivu
            due = at is not None and t >= at
            if name == "ivu" and f.restart_ivu_below_kmh is not None:
                due = due or mps_to_kmh(self.limit) < f.restart_ivu_below_kmh
            if due and not self.restarted[name]:
                agent.kill()
                self.restarted[name] = True
                self.kills[name] = {
                    "t_s": t,
                    "x_m": self.car.x_m,
                    "speed_kmh": mps_to_kmh(self.car.v_mps),
                    "limit_kmh": mps_to_kmh(self.limit),
                }
                self._pending_restart[name] = t + f.restart_gap_s
            if name in self._pending_restart and t >= self._pending_restart[name]:
                agent.start()
                del self._pending_restart[name]

    def _radio(self, t: float) -> None:
        """RSU (and marker) -> channel at the vehicle's position -> IVU."""
        while (msg := self.rx.recv(timeout_s=0.0)) is not None:
            self.counts["frames_from_rsu"] += 1
            self.recording.append(msg.data)
            if len(msg.data) == p.SECURED_BEACON_BYTES:
                self._last_frame = msg.data
            self._through(msg.data, self.link, t, "")
        if self.mrx is None or self.mlink is None:
            return
        while (msg := self.mrx.recv(timeout_s=0.0)) is not None:
            self.counts["marker_frames_from_rsu"] += 1
            self._through(msg.data, self._marker_link_of(msg.data), t, "marker_")

    def _marker_link_of(self, data: bytes) -> Link:
        """The link a marker frame takes: the lead's if it announces the lead's distance."""
        assert self.mlink is not None
        m = self.site.rsu.marker
        if self.mlead is None or m is None:
            return self.mlink
        try:
            frame = p.parse_frame(data).message
        except FrameError:
            return self.mlink
        lead = m.distance_m + p.MARKER_LEAD_M
        if isinstance(frame, p.MarkerFrame) and abs(frame.distance_m - lead) < 0.05:
            return self.mlead
        return self.mlink

    def _through(self, data: bytes, link: Link, t: float, kind: str) -> None:
        if self.faults.dropping(t):
            self.counts["dropped_burst"] += 1
            return
        got = link.receive(self.car.x_m)
        if not got.detected:
            self.counts[f"{kind}lost_channel"] += 1
            return
        if not got.decoded:
            self.counts["undecoded"] += 1
            data = fl.broken_crc(data)
        self.tx.send(data, rssi_dbm=got.rssi_dbm)
        self.counts[f"{kind}forwarded"] += 1

    def _inject(self, t: float) -> None:
        """Faults: a flood of forgeries and a replay (at the vehicle, strong signal)."""
        f = self.faults
        if f.flood_factor > 0:
            self._flood_credit += f.flood_factor * self.sc.channel.beacon_rate_hz * self.h_s
            while self._flood_credit >= 1.0:
                self._flood_credit -= 1.0
                if self._last_frame is not None and self.rng.random() < 0.5:
                    frame = fl.forge_with_genuine_digest(self.rng, self._last_frame)
                else:
                    frame = fl.forged_frame(self.rng, self.attacker)
                self.tx.send(frame, rssi_dbm=STRONG_RSSI_DBM)
                self.counts["forged_sent"] += 1
        if f.replay_at_s is not None and not self._replay_done and t >= f.replay_at_s:
            for frame in list(self.recording):
                self.tx.send(frame, rssi_dbm=STRONG_RSSI_DBM)
                self.counts["replayed_sent"] += 1
            self._replay_done = True

    def _drive(self, t: float) -> None:
        """The limiter ECU takes the IVU's commands; the vehicle moves; CAN reports it."""
        ecu = self.ecu
        rejected, accepted = ecu.rejected, ecu.accepted
        st = ecu.poll(t)
        self.counts["limit_commands"] += ecu.accepted - accepted
        self.counts["bad_limit_commands"] += ecu.rejected - rejected
        if st.fault == "timeout":
            self.counts["limiter_timeouts"] += 1
        self.limit = st.limit_mps
        car = self.car
        car.step(self.limit, self.h_s)
        self.trace.add(t, car.x_m, car.v_mps, self.limit, car.a_mps2)
        self._send_vehicle_state(car.v_mps, car.odometer_m)

    def _wait_ready(self, timeout_s: float = 60.0) -> None:
        """Until the RSU sends frames and the IVU answers on CAN (it commands every tick)."""
        from rfbump.backends.can_limiter import CMD_ID

        deadline = time.monotonic() + timeout_s
        rsu_ok = ivu_ok = False
        while time.monotonic() < deadline and not (rsu_ok and ivu_ok):
            if self.rx.recv(timeout_s=0.05) is not None:
                rsu_ok = True
            self._send_vehicle_state(0.0, 0.0)
            m = self.bus.recv(timeout=0.05)
            if m is not None and m.arbitration_id == CMD_ID:
                ivu_ok = True
            for agent in (self.rsu, self.ivu):
                if not agent.alive():
                    raise AgentError(
                        f"the {agent.name} agent exited during start-up:\n{agent.tail()}"
                    )
        if not (rsu_ok and ivu_ok):
            raise AgentError(f"agents not ready after {timeout_s} s (rsu {rsu_ok}, ivu {ivu_ok})")

    # -- metrics --------------------------------------------------------------------------
    def _metrics(self, codes: dict[str, int | None]) -> dict[str, Any]:
        sc, site = self.sc, self.site
        ivu_events = self.ivu.events()
        rsu_events = self.rsu.events()
        transitions = [e for e in ivu_events if e.get("event") == "transition"]
        final_state = transitions[-1]["to_state"] if transitions else "LISTENING"
        zone_err = zone_start_error_m(site, self.trace)
        ivu_counts: dict[str, int] = {}
        for e in ivu_events:
            if e.get("event") == "stop":
                for k, val in e.get("counts", {}).items():
                    ivu_counts[k] = ivu_counts.get(k, 0) + int(val)
        t = self.trace.t_s
        return {
            "scenario": sc.name,
            "seed": sc.seed,
            **vehicle_metrics(site, self.trace, self.x0_m, self.h_s),
            "ivu_zone_start_error_m": pct([zone_err]),
            "early_zone_holds": early_zone_hold(zone_err),
            "final_ivu_states": {final_state: 1},
            "steps": len(t),
            "vehicle_rsu_steps": len(t),
            "hil": {
                "real_time": True,
                "positioning": site.positioning,
                "gnss": self.gps is not None,
                "ivu_params": self.ivu_params,
                "max_limit_rise_before_zone_end_mps2": max_limit_rise_mps2(self.trace, site),
                "step_s": self.h_s,
                "ivu_tick_s": self.ivu_tick_s,
                "odometer_scale": self.car.odometer_scale,
                "ivu_zone_mode_entered_before_zone_m": zone_mode_entry_m(
                    site, self.x0_m, ivu_events
                ),
                "duration_s": float(t[-1]) if t else 0.0,
                "start_x_m": self.x0_m,
                "channel": f"the simulator's channel ({sc.channel.pathloss.model}, shadowing "
                f"{sc.channel.shadowing_db} dB, fading {sc.channel.fading.model})"
                + (", the marker's link" if self.mlink is not None else ""),
                "rig": dict(self.counts),
                "ivu_frames": ivu_counts,
                "ivu_transitions": [(e["from_state"], e["to_state"]) for e in transitions],
                "ivu_marker_passes": [e for e in ivu_events if e.get("event") == "marker_pass"],
                "ivu_restored": any(e.get("event") == "state_restored" for e in ivu_events),
                "rsu_starts": self.rsu.starts,
                "ivu_starts": self.ivu.starts,
                "kills": self.kills,
                "rsu_restarted": self.restarted["rsu"],
                "ivu_restarted": self.restarted["ivu"],
                "rsu_seq_restarts": [
                    e.get("next_seq") for e in rsu_events if e.get("event") == "start"
                ],
                "gpsd": None if self.gps is None else self.gps.summary(),
                "exit_codes": codes,
                "work_dir": str(self.work),
            },
        }

    def trace_arrays(self) -> dict[str, np.ndarray]:
        """The per-tick trace as arrays."""
        return self.trace.arrays()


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
    faults: fl.Faults | None = None,
    keep: str | None = None,
    max_time_s: float | None = None,
    ivu_params: str = "scenario",
    positioning: str | None = None,
    gnss: bool | None = None,
    ivu_tick_s: float | None = None,
) -> dict[str, Any]:
    """Run the rig on a scenario (a file or a shipped name); return the metrics.

    ``ivu_params = "default"`` runs the IVU with the controller's defaults
    instead of the simulator's parameters for the scenario; ``positioning``
    overrides the scenario's (``rssi``, ``marker``, ``gnss``).
    """
    from rfbump import scenarios

    site = hil_site(scenarios.load(str(scenario_file)), positioning)
    if math.isfinite(site.speed_kmh) and site.speed_kmh <= 0:
        raise ParameterError("speed_kmh", site.speed_kmh, "> 0")
    with work_dir(keep) as work:
        rig = Rig(
            site,
            work,
            start_before_rsu_m=start_before_rsu_m,
            faults=faults,
            max_time_s=max_time_s,
            ivu_params=ivu_params,
            gnss=gnss,
            ivu_tick_s=ivu_tick_s,
        )
        result = rig.run()
        if keep:
            arrays: dict[str, Any] = rig.trace_arrays()
            np.savez(work / "trace.npz", **arrays)
        return result


__all__ = ["LIMITER_HOLD_S", "Rig", "run_hil", "work_dir"]
