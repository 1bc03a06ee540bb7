"""The IVU's GNSS in the rig: a real gpsd, fed live NMEA of the emulated vehicle's position.

The rig opens a pseudo-terminal, starts ``gpsd`` on it (listening on a
loopback port only) and writes, at each of the receiver's epochs, the
sentences a receiver sends (:func:`rfbump.backends.nmea_out.drive_to_nmea`:
GGA, GSA, RMC, VTG) for the fix the simulator's receiver model gives the
vehicle (:func:`rfbump.sim.sensors.gnss_tick` with
:class:`rfbump.sim.scenario.GnssSpec`: white noise, a Gauss-Markov bias,
multipath jumps, outages, a spoofer), keyed as the simulator keys its
vehicle 0, so that the rig's receiver makes the simulator's errors where
the rig's vehicle is. The stated accuracy goes out as HDOP, which gpsd turns
back into :math:`\\sigma = HDOP \times 7.76` m. The IVU agent reads gpsd with its
``gpsd`` backend, as on a vehicle.

This is what ``gpsfake`` does (a pty, gpsd on it, NMEA written to it), but
live: gpsfake replays a log fixed before the run starts, and the rig's
vehicle moves as the IVU's limit commands make it, so its log cannot be
written in advance.
"""

from __future__ import annotations

import math
import os
import pathlib
import random
import shutil
import signal
import socket
import subprocess
import termios
import time
import tty
from typing import Any

import numpy as np

from rfbump.backends.nmea_out import DriveSample, drive_to_nmea
from rfbump.errors import AgentError
from rfbump.ivu.geometry import offset

from .site import HilSite

GPSD_SIGMA_PER_HDOP_M = 19.0 / math.sqrt(-2.0 * math.log(0.05))
"""gpsd's one-sigma horizontal error per unit of HDOP (its 95 % eph is HDOP x 19 m) [m]."""


def gpsd_available() -> str | None:
    """The gpsd executable, or ``None`` if it is not installed."""
    return shutil.which("gpsd") or (
        "/usr/sbin/gpsd" if os.access("/usr/sbin/gpsd", os.X_OK) else None
    )


def port_outside_the_ephemeral_range() -> int:
    """A free loopback TCP port below Linux's ephemeral range (32768-60999).

    gpsd (or gpsfake) takes a moment to bind the port it is given; a port from
    the ephemeral range could meanwhile go to some process's outgoing
    connection.
    """
    rng = random.Random()
    for _ in range(200):
        port = rng.randrange(20000, 32000)
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    raise AgentError("no free loopback port in 20000-32000 for gpsd")


def gpsd_answers(port: int) -> bool:
    """Whether a gpsd listens there: it greets every client with a VERSION report."""
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=1.0) as s:
            s.settimeout(2.0)
            return b'"class":"VERSION"' in s.recv(4096)
    except OSError:
        return False


def stop_process_group(p: subprocess.Popen[bytes]) -> None:
    """End a process started in its own group (gpsd, gpsfake and what it spawned).

    SIGTERM, then SIGKILL if it has not ended within 10 s.
    """
    if p.poll() is None:
        os.killpg(p.pid, signal.SIGTERM)
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=10)


class GpsdFeed:
    """gpsd on a pty, and the NMEA of the emulated vehicle written to it."""

    def __init__(self, work: pathlib.Path, site: HilSite, seed: int) -> None:
        exe = gpsd_available()
        if exe is None:
            raise AgentError("GNSS in the HIL rig needs gpsd (Debian package gpsd)")
        self.exe = exe
        self.work = work
        self.site = site
        self.spec = site.scenario.gnss
        self.seed = seed
        self.port = port_outside_the_ephemeral_range()
        self.proc: subprocess.Popen[bytes] | None = None
        self._master = self._slave = -1
        self._epochs = self._valid_epochs = 0
        self._state = np.zeros((7, 1))  # rfbump.sim.sensors.G_ROWS
        self._state[2] = -1.0  # G_EPOCH: none yet
        self._out = self._g()
        outages = np.array(self.spec.outages, dtype=np.float64).reshape(-1, 2)
        self._outage = (np.ascontiguousarray(outages[:, 0]), np.ascontiguousarray(outages[:, 1]))

    def start(self, timeout_s: float = 30.0) -> None:
        """Open the pty, start gpsd on it, wait until it answers."""
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        attrs = termios.tcgetattr(self._slave)
        attrs[4] = attrs[5] = termios.B9600
        termios.tcsetattr(self._slave, termios.TCSANOW, attrs)
        device = os.ttyname(self._slave)
        log = (self.work / "gpsd.log").open("ab")
        cmd = [self.exe, "-N", "-n", "-b", "-S", str(self.port),
               "-F", str(self.work / "gpsd.sock"), device]  # fmt: skip
        self.proc = subprocess.Popen(
            cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
        )
        log.close()
        # Compile the receiver model before the clock starts (a scratch state).
        state, self._state = self._state, self._state.copy()
        self._model(0.0, 0.1, 0.0, 0.0, 0.0)
        self._state, self._out = state, self._g()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                break
            if gpsd_answers(self.port):
                return
            time.sleep(0.1)
        tail = (self.work / "gpsd.log").read_text(errors="replace")[-1000:]
        self.stop()
        raise AgentError(f"gpsd did not start on 127.0.0.1:{self.port}: {tail}")

    def _g(self) -> dict[str, np.ndarray]:
        return {
            "valid": np.zeros(1, dtype=np.bool_), "along": np.zeros(1), "cross": np.zeros(1),
            "sigma": np.full(1, np.nan), "course": np.full(1, np.nan), "t": np.full(1, -1.0),
        }  # fmt: skip

    def _model(self, t_s: float, h_s: float, x_old: float, x_now: float, v: float) -> None:
        from rfbump.sim import sensors

        s, o = self.spec, self._out
        sensors.gnss_tick(
            0, 1, t_s, h_s, self.seed, np.zeros(1, dtype=np.int64), np.array([x_old]),
            np.array([x_now]), np.array([self.site.lane_y_m]), np.array([v]), np.ones(1),
            np.zeros(1, dtype=np.int64), self._state, s.rate_hz, s.white_m, s.bias_m,
            s.bias_tau_s, s.multipath_per_min, s.multipath_m, s.multipath_s, s.outage_share,
            self._outage[0], self._outage[1], s.spoof_offset_m, s.spoof_from_m,
            s.spoof_drag_mps, s.course_sd_deg,
            o["valid"], o["along"], o["cross"], o["sigma"], o["course"], o["t"],
        )  # fmt: skip

    def step(self, t_s: float, h_s: float, x_old: float, x_now: float, v_mps: float) -> bool:
        """The vehicle moved from ``x_old`` to ``x_now`` [m] in the step ending at ``t_s``;
        write the epoch's sentences if the receiver has one. Returns whether it wrote."""
        o = self._out
        before = float(self._state[2, 0])  # G_EPOCH of rfbump.sim.sensors
        self._model(t_s, h_s, x_old, x_now, v_mps)
        if float(self._state[2, 0]) == before:
            return False  # no new epoch
        sc = self.site.scenario
        valid = bool(o["valid"][0])
        lat, lon = offset(
            sc.site_lat_deg, sc.site_lon_deg, sc.bearing_deg, float(o["along"][0]),
            -float(o["cross"][0]),
        )  # fmt: skip
        sigma = float(o["sigma"][0])
        course = float(o["course"][0])
        sample = DriveSample(
            time_s=time.time(),
            lat_deg=lat,
            lon_deg=lon,
            course_deg=(course + sc.bearing_deg) % 360.0 if math.isfinite(course) else math.nan,
            speed_mps=v_mps,
            hdop=max(sigma / GPSD_SIGMA_PER_HDOP_M, 0.1) if math.isfinite(sigma) else math.nan,
            valid=valid,
        )
        text = "".join(line + "\r\n" for line in drive_to_nmea([sample]))
        try:
            os.write(self._master, text.encode("ascii"))
        except OSError:
            return False
        self._epochs += 1
        self._valid_epochs += int(valid)
        return True

    def stop(self) -> None:
        """Stop gpsd and close the pty."""
        if self.proc is not None:
            stop_process_group(self.proc)
        for fd in (self._master, self._slave):
            if fd >= 0:
                os.close(fd)
        self._master = self._slave = -1

    def summary(self) -> dict[str, Any]:
        """What the feed did (for the run's ``hil`` section)."""
        return {
            "port": self.port,
            "epochs": self._epochs,
            "valid_epochs": self._valid_epochs,
            "exit_code": None if self.proc is None else self.proc.returncode,
        }


__all__ = ["GpsdFeed", "gpsd_available"]
