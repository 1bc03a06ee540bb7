"""RSSI of each RSU's beacon at SUMO's vehicle positions, as the simulator computes it.

Each RSU is a :class:`rfbump.sim.scenario.RsuSpec` (its transmitter and
payload) in the simulator's road frame: x along the road, y lateral
(positive to the left of the forward direction). On the generated road
SUMO's network coordinates *are* that frame (see
:mod:`rfbump.sumo.network`); on a user's network a frame is set at the RSU
(origin and heading) and positions are rotated into it. The received power
follows the simulator's tick (:func:`rfbump.sim.engine.run`, step 2):

.. math::
    P_{rx} = \\bar P_{rx}(x, y) + S - B + F \\quad [\\mathrm{dBm}]

with the median :func:`rfbump.radio.channel.mean_rx_power_dbm`, a
Gudmundson-correlated shadowing :math:`S` per (vehicle, RSU) advanced by
the distance moved along the road, the 3GPP highway model's vehicle
blockage :math:`B` (:func:`rfbump.radio.channel.blockage_db`) and a fresh
small-scale fading :math:`F` per frame. Only vehicles within the RSU's
radio range (:func:`rfbump.radio.channel.radio_range_m`) are evaluated; a
frame is received when :math:`P_{rx}` is above the detection level and
decoded with probability :math:`1 - \\mathrm{PER}(P_{rx})`. Beacons go out
at ``beacon_rate_hz`` with a random phase per RSU, at most one per tick.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from rfbump.radio.channel import ChannelParams, blockage_db, mean_rx_power_dbm, radio_range_m
from rfbump.radio.fading import fading_db
from rfbump.radio.shadowing import correlation

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]


class RadioLink:
    """Per-tick beacon reception for one RSU and a pool of vehicle rows.

    Parameters
    ----------
    spec
        The RSU (an :class:`rfbump.sim.scenario.RsuSpec`), in the road frame.
    channel
        Channel model (path loss, shadowing, blockage, fading, frame errors).
    capacity
        Number of vehicle rows (grows with :meth:`resize`).
    frame
        ``(x0, y0, heading)``: the road frame's origin in network
        coordinates [m] and its x axis [rad, counter-clockwise from +x];
        ``(0, 0, 0)`` when the network is the road frame.
    phase_s
        Beacon phase [s], in ``[0, 1 / beacon_rate_hz)``.
    """

    def __init__(
        self,
        spec: Any,
        channel: ChannelParams,
        capacity: int,
        frame: tuple[float, float, float] = (0.0, 0.0, 0.0),
        phase_s: float = 0.0,
    ) -> None:
        self.spec = spec
        self.tx = spec.tx
        self.channel = channel
        self.range_m = radio_range_m(channel, spec.tx) if spec.enabled else 0.0
        self.frame = frame
        self._identity = frame == (0.0, 0.0, 0.0)
        self.phase_s = phase_s
        self.shadow_db = np.zeros(capacity)
        self.shadow_x = np.full(capacity, np.nan)

    def resize(self, capacity: int) -> None:
        """Grow to ``capacity`` rows (new rows start unset)."""
        extra = capacity - self.shadow_db.shape[0]
        if extra > 0:
            self.shadow_db = np.concatenate([self.shadow_db, np.zeros(extra)])
            self.shadow_x = np.concatenate([self.shadow_x, np.full(extra, np.nan)])

    def reset_rows(self, row: int) -> None:
        """A newly assigned row starts with fresh shadowing."""
        self.shadow_db[row] = 0.0
        self.shadow_x[row] = np.nan

    def beacon_due(self, time_s: float, dt_s: float) -> bool:
        """Whether this RSU sends a beacon in the tick ending at ``time_s``."""
        if not self.spec.enabled:
            return False
        rate = self.channel.beacon_rate_hz
        return bool(
            math.floor((time_s - self.phase_s) * rate)
            != math.floor((time_s - dt_s - self.phase_s) * rate)
        )

    def to_road(self, x_m: FloatArray, y_m: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Network coordinates -> the road frame [m]."""
        if self._identity:
            return x_m, y_m
        x0, y0, h = self.frame
        c, s = math.cos(h), math.sin(h)
        dx, dy = x_m - x0, y_m - y0
        return dx * c + dy * s, -dx * s + dy * c

    def receive(
        self,
        rows: IntArray,
        x_m: FloatArray,
        y_m: FloatArray,
        rng: np.random.Generator,
    ) -> tuple[IntArray, FloatArray, BoolArray]:
        """One beacon at the vehicles ``rows`` at network positions ``x_m, y_m``, shapes (k,).

        Returns
        -------
        (cand, rssi_dbm, decoded)
            ``cand``: indices into ``rows`` of the vehicles within radio
            range, shape (c,); their received power [dBm] (NaN where the
            frame was not detected) and whether it decoded, shapes (c,).
        """
        rx, ry = self.to_road(x_m, y_m)
        tx = self.tx
        cand = np.flatnonzero(np.abs(rx - tx.x_m) < self.range_m)
        if cand.size == 0:
            return cand, np.zeros(0), np.zeros(0, dtype=bool)
        gr = rows[cand]
        xc, yc = rx[cand], ry[cand]
        ch = self.channel
        power = mean_rx_power_dbm(ch, tx, xc, yc)
        if ch.shadowing_db > 0.0:
            prev = self.shadow_x[gr]
            fresh = np.isnan(prev)
            rho = np.where(
                fresh, 0.0, correlation(np.where(fresh, 0.0, xc - prev), ch.decorrelation_m)
            )
            s_new = rho * self.shadow_db[gr] + ch.shadowing_db * np.sqrt(
                1.0 - rho * rho
            ) * rng.standard_normal(cand.size)
            self.shadow_db[gr] = s_new
            self.shadow_x[gr] = xc
            power = power + s_new
        if ch.fading.model != "none":
            power = power + fading_db(ch.fading, cand.size, rng)
        if ch.pathloss.model == "3gpp_highway":
            dist = np.hypot(np.hypot(xc - tx.x_m, yc - tx.y_m), ch.rx_height_m - tx.height_m)
            power = power - blockage_db(ch, dist, rng)
        received = power >= ch.detect_dbm
        decoded = received & ch.frame.decoded(power, rng)
        return cand, np.where(received, power, np.nan), decoded
