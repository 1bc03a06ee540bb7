r"""The emulated radio channel between the real RSU agent and the emulated vehicle.

Each frame the RSU agent sends is given the received power it would have at
the vehicle's position, with the simulator's own channel models
(:mod:`rfbump.radio.channel` and the scenario's :class:`ChannelParams`):

.. math::
    P_{rx} = \bar P(x) + S_{site}(x) + S(x) + F + B + R \quad [\mathrm{dBm}]

with :math:`\bar P` the median link (:func:`rfbump.radio.channel.mean_rx_power_dbm`:
the path-loss model, the yagi's pattern, Table II's budget), :math:`S_{site}`
the site's fixed shadowing field (:func:`rfbump.sim.engine.site_field`, the
one the simulator's vehicles meet and its survey learns), :math:`S` the
vehicle's own Gudmundson-correlated shadowing
(:func:`rfbump.radio.shadowing.advance_shadowing_db`), :math:`F` the
small-scale fading (:func:`rfbump.radio.fading.fading_db`), :math:`B` the
NLOSv blockage of ``3gpp_highway`` (:func:`rfbump.radio.channel.blockage_db`)
and :math:`R` the receiver's own offset (``receiver_sd_db``, one draw per
run). A frame below the detection threshold is lost; one detected but not
decoded (:meth:`rfbump.radio.per.FrameErrorModel.decoded`) reaches the IVU
with its RSSI and a broken CRC, as a real receiver reports it.

A marker's frames go through the marker's own link
(:func:`rfbump.sim.engine.marker_radio`: its transmitter beside the road,
its short-range shadowing and Rician fading). Draws come from one generator
seeded with the scenario's seed. (The simulator draws its values keyed by
vehicle and tick; the rig's frames arrive at real-time instants, so it draws
them in arrival order from the same distributions.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rfbump.radio.channel import ChannelParams, Transmitter, blockage_db, mean_rx_power_dbm
from rfbump.radio.fading import fading_db
from rfbump.radio.shadowing import advance_shadowing_db, initial_shadowing_db
from rfbump.sim.scenario import RsuSpec, Scenario


@dataclass
class Reception:
    """One frame at the vehicle: its RSSI [dBm], and whether it was detected and decoded."""

    rssi_dbm: float
    detected: bool
    decoded: bool


class Link:
    """One transmitter's link to the emulated vehicle (see the module docstring).

    Parameters
    ----------
    channel, tx
        The channel's parameters and the transmitter.
    lane_y_m
        The vehicle's lateral position [m].
    rng
        Source of every draw of this link.
    site_field
        The site's fixed shadowing along the lane: ``(values_db, x0_m, step_m)``,
        or ``None`` (none).
    receiver_db
        The receiver's own offset [dB].
    """

    def __init__(
        self,
        channel: ChannelParams,
        tx: Transmitter,
        lane_y_m: float,
        rng: np.random.Generator,
        *,
        site_field: tuple[np.ndarray, float, float] | None = None,
        receiver_db: float = 0.0,
    ) -> None:
        self.channel = channel
        self.tx = tx
        self.y = np.array([lane_y_m])
        self.rng = rng
        self.site_field = site_field
        self.receiver_db = receiver_db
        self._shadow = initial_shadowing_db(1, channel.shadowing_db, rng)
        self._x_last: float | None = None

    def median_dbm(self, x_m: float) -> float:
        """Median received power at ``x_m`` [dBm] (no shadowing, fading or blockage)."""
        return float(mean_rx_power_dbm(self.channel, self.tx, np.array([x_m]), self.y)[0])

    def _site_db(self, x_m: float) -> float:
        if self.site_field is None:
            return 0.0
        values, x0, step = self.site_field
        if values.size < 2:
            return float(values[0]) if values.size else 0.0
        pos = (x_m - x0) / step
        k = min(max(math.floor(pos), 0), values.size - 2)
        f = min(max(pos - k, 0.0), 1.0)
        return float(values[k] * (1.0 - f) + values[k + 1] * f)

    def receive(self, x_m: float) -> Reception:
        """A frame sent now, with the vehicle at ``x_m`` [m]."""
        ch = self.channel
        step = 0.0 if self._x_last is None else abs(x_m - self._x_last)
        self._x_last = x_m
        if ch.shadowing_db > 0.0 and step > 0.0:
            self._shadow = advance_shadowing_db(
                self._shadow, np.array([step]), ch.shadowing_db, ch.decorrelation_m, self.rng
            )
        rx = self.median_dbm(x_m) + self._site_db(x_m) + float(self._shadow[0])
        rx += float(fading_db(ch.fading, 1, self.rng)[0]) + self.receiver_db
        tx = self.tx
        d3 = math.dist((x_m, float(self.y[0]), ch.rx_height_m), (tx.x_m, tx.y_m, tx.height_m))
        rx -= float(blockage_db(ch, np.array([d3]), self.rng)[0])
        if rx < ch.detect_dbm:
            return Reception(rx, False, False)
        decoded = bool(ch.frame.decoded(np.array([rx]), self.rng)[0])
        return Reception(rx, True, decoded)


def rsu_link(scenario: Scenario, rsu: RsuSpec, lane_y_m: float, rng: np.random.Generator) -> Link:
    """The RSU's beacon link to a vehicle in the lane at ``lane_y_m`` [m]."""
    from rfbump.sim.engine import scenario_lanes, site_field

    ch = scenario.channel
    lanes = scenario_lanes(scenario)
    index = next(i for i, r in enumerate(scenario.rsus) if r.rsu_id == rsu.rsu_id)
    lane = int(np.searchsorted(lanes, lane_y_m))
    field, x0, step = site_field(scenario, lanes, -50.0, scenario.road_length_m + 50.0)
    receiver = float(rng.normal(0.0, ch.receiver_sd_db)) if ch.receiver_sd_db > 0 else 0.0
    return Link(
        ch, rsu.tx, lane_y_m, rng, site_field=(field[index, lane], x0, step), receiver_db=receiver
    )


def marker_link(
    scenario: Scenario,
    rsu: RsuSpec,
    lane_y_m: float,
    rng: np.random.Generator,
    lead: bool = False,
) -> Link:
    """The link of ``rsu``'s marker (or its group's lead) to a vehicle in the lane at ``lane_y_m``.

    The marker's shadowing (``shadowing_db`` over ``decorrelation_m``) is its own.
    """
    from dataclasses import replace

    from rfbump.sim.engine import marker_radio

    m = rsu.marker
    assert m is not None
    mch, tx = marker_radio(scenario, rsu, lead)
    mch = replace(mch, shadowing_db=m.shadowing_db, decorrelation_m=m.decorrelation_m)
    return Link(mch, tx, lane_y_m, rng)


__all__ = ["Link", "Reception", "marker_link", "rsu_link"]
