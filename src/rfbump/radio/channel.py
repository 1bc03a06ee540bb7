"""The RSU-to-vehicle channel: link geometry, received power, frame decoding.

Received power of one beacon at a vehicle:

.. math::
    P_{rx} = P_{tx} + G_{tx}(\\varphi, \\theta) - L_{tx} + G_{rx} - L_{rx} - L_o
             - L_{path}(d) + S + F \\quad [\\mathrm{dBm}]

(the paper's eq. 4 with the yagi's pattern in place of its boresight gain),
where :math:`S` is the Gudmundson-correlated shadowing
(:mod:`rfbump.radio.shadowing`), :math:`F` the small-scale fading
(:mod:`rfbump.radio.fading`) and for ``3gpp_highway`` a vehicle blockage loss
drawn when the link is not line of sight (TR 37.885 clause 6.2.1).
A frame is *received* (its RSSI is measured) when the preamble is detected,
i.e. :math:`P_{rx} \\ge S_{rx} - m_{det}`, and *decoded* with probability
:math:`1 - \\mathrm{PER}(P_{rx})` (:mod:`rfbump.radio.per`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from rfbump import paper
from rfbump.errors import ParameterError
from rfbump.radio.antenna import YagiPattern
from rfbump.radio.fading import FadingParams
from rfbump.radio.pathloss import (
    PathlossParams,
    highway_blockage_mean_std_db,
    highway_los_probability,
    path_loss_db,
)
from rfbump.radio.per import FrameErrorModel

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

# Head-room above the mean received power that a link is still evaluated
# within, beyond the shadowing's 4 sigma: the 1e-5 upper quantile of Rayleigh
# fading is 10.6 dB.
FADING_HEADROOM_DB = 12.0


@dataclass(frozen=True)
class ChannelParams:
    """Everything about the radio channel that is not geometry.

    Attributes
    ----------
    pathloss
        The path-loss model.
    shadowing_db
        Log-normal shadowing standard deviation [dB] (0: off) of the part each
        vehicle meets on its own (other vehicles, its antenna's mounting).
    decorrelation_m
        Gudmundson decorrelation distance [m] (both parts).
    site_shadowing_db
        Deviation [dB] of the site's fixed shadowing (terrain, trees,
        buildings): the same for every vehicle at the same place in the same
        lane, so a survey can learn it. 0: off.
    site_seed
        Seed of the site's fixed shadowing field.
    site_changed
        Share of the fixed field's variance that has changed since the site
        was surveyed (new vegetation, a building) [0, 1]: the field is
        :math:`\\sqrt{1-c}\\,F_0 + \\sqrt{c}\\,F_1`, with :math:`F_0` the surveyed field.
    fading
        Small-scale fading model.
    frame
        Frame error model (sensitivity, PER, noise).
    detect_margin_db
        Preamble detection below the sensitivity [dB]: frames weaker than
        ``sensitivity - detect_margin_db`` are not even seen.
    beacon_rate_hz
        Beacons per second per RSU.
    rx_gain_dbi, rx_loss_db, other_losses_db
        The IVU's antenna gain and feeder loss, and the link's other losses.
        The defaults lump Table II's fixed terms into ``other_losses_db``
        (:data:`rfbump.paper.TABLE2_NET_LOSSES_DB`, 7 dB = transmitter loss
        5 + miscellaneous 5 + receiver loss 5 - receive antenna gain 8), with
        0 dBi and 0 dB in the other two: the same received power as the
        table's split, with the arithmetic the survey and every seeded run
        were made with.
    rx_height_m
        IVU antenna height above the road [m].
    receiver_sd_db
        Spread of the receivers' own RSSI offsets [dB]: each vehicle's
        antenna, its mounting and cable, its chipset's calibration, constant
        for that vehicle (a draw per vehicle). 0: every receiver the same.
    freq_hz
        Carrier frequency [Hz] (paper: 2.4 GHz).
    """

    pathloss: PathlossParams = field(default_factory=PathlossParams)
    shadowing_db: float = 0.0
    decorrelation_m: float = 20.0
    site_shadowing_db: float = 0.0
    site_seed: int = 0
    site_changed: float = 0.0
    fading: FadingParams = field(default_factory=FadingParams)
    frame: FrameErrorModel = field(
        default_factory=lambda: FrameErrorModel(sensitivity_dbm=paper.RX_SENSITIVITY_DBM)
    )
    detect_margin_db: float = 3.0
    beacon_rate_hz: float = 10.0
    rx_gain_dbi: float = 0.0
    rx_loss_db: float = 0.0
    other_losses_db: float = paper.TABLE2_NET_LOSSES_DB
    rx_height_m: float = 1.5
    receiver_sd_db: float = 0.0
    freq_hz: float = paper.FREQ_HZ

    def __post_init__(self) -> None:
        if not (0.0 <= self.shadowing_db <= 20.0):
            raise ParameterError("channel.shadowing_db", self.shadowing_db, "[0, 20] dB")
        if not (0.0 <= self.site_shadowing_db <= 20.0):
            raise ParameterError("channel.site_shadowing_db", self.site_shadowing_db, "[0, 20] dB")
        if not (0 <= self.site_seed < 2**63):
            raise ParameterError("channel.site_seed", self.site_seed, "[0, 2^63)")
        if not (0.0 <= self.site_changed <= 1.0):
            raise ParameterError("channel.site_changed", self.site_changed, "[0, 1]")
        if not (0.1 <= self.decorrelation_m <= 1000.0):
            raise ParameterError("channel.decorrelation_m", self.decorrelation_m, "[0.1, 1000] m")
        if not (0.0 <= self.detect_margin_db <= 20.0):
            raise ParameterError("channel.detect_margin_db", self.detect_margin_db, "[0, 20] dB")
        if not (0.1 <= self.beacon_rate_hz <= 1000.0):
            raise ParameterError("channel.beacon_rate_hz", self.beacon_rate_hz, "[0.1, 1000] Hz")
        if not (1e8 <= self.freq_hz <= 1e11):
            raise ParameterError("channel.freq_hz", self.freq_hz, "[1e8, 1e11] Hz")
        if not (0.0 <= self.receiver_sd_db <= 10.0):
            raise ParameterError("channel.receiver_sd_db", self.receiver_sd_db, "[0, 10] dB")
        if not (0.1 <= self.rx_height_m <= 10.0):
            raise ParameterError("channel.rx_height_m", self.rx_height_m, "[0.1, 10] m")

    @property
    def detect_dbm(self) -> float:
        """Weakest frame whose RSSI is measured [dBm]."""
        return self.frame.sensitivity_dbm - self.detect_margin_db


@dataclass(frozen=True)
class Transmitter:
    """One RSU's radio as the channel sees it.

    Attributes
    ----------
    x_m, y_m, height_m
        Antenna position: along the road, lateral (positive left of the
        forward direction), height [m].
    boresight_deg
        Azimuth the yagi points to, measured from the road's forward (+x)
        axis, counter-clockwise [deg] (180: toward forward traffic that
        approaches from smaller x).
    tilt_deg
        Boresight elevation [deg] (negative: down).
    tx_power_dbm, tx_loss_db
        Transmit power, and a feeder loss beyond the Table II losses that
        :class:`ChannelParams` already lumps in (default 0 dB).
    antenna
        The pattern.
    """

    x_m: float
    y_m: float = 0.0
    height_m: float = 5.0
    boresight_deg: float = 180.0
    tilt_deg: float = 0.0
    tx_power_dbm: float = paper.TX_POWER_DBM
    tx_loss_db: float = 0.0
    antenna: YagiPattern = field(default_factory=YagiPattern)


def mean_rx_power_dbm(
    channel: ChannelParams, tx: Transmitter, x_m: FloatArray, y_m: FloatArray
) -> FloatArray:
    """Median received power [dBm] (no shadowing, fading or blockage), shape of ``x_m``.

    Parameters
    ----------
    x_m, y_m
        Receiver positions along the road and lateral [m], shape (n,).
    """
    dx = np.asarray(x_m, dtype=np.float64) - tx.x_m
    dy = np.asarray(y_m, dtype=np.float64) - tx.y_m
    dz = channel.rx_height_m - tx.height_m
    horizontal = np.hypot(dx, dy)
    d3 = np.hypot(horizontal, dz)
    az = np.degrees(np.arctan2(dy, dx)) - tx.boresight_deg
    el = np.degrees(np.arctan2(dz, horizontal)) - tx.tilt_deg
    gain = tx.antenna.gain_db(az, el)
    loss = path_loss_db(
        channel.pathloss, d3, horizontal, channel.freq_hz, tx.height_m, channel.rx_height_m
    )
    return np.asarray(
        tx.tx_power_dbm
        - tx.tx_loss_db
        + gain
        + channel.rx_gain_dbi
        - channel.rx_loss_db
        - channel.other_losses_db
        - loss
    )


def blockage_db(
    channel: ChannelParams, distance_m: FloatArray, rng: np.random.Generator
) -> FloatArray:
    """Extra loss [dB] of ``3gpp_highway`` links drawn NLOSv (TR 37.885 6.2.1), else 0."""
    n = distance_m.shape[0]
    if channel.pathloss.model != "3gpp_highway" or channel.pathloss.blockage == "none" or n == 0:
        return np.zeros(n)
    p_los = highway_los_probability(distance_m)
    nlos = rng.random(n) >= p_los
    mean, std = highway_blockage_mean_std_db(distance_m, channel.pathloss.blockage)
    loss = np.maximum(mean + std * rng.standard_normal(n), 0.0)
    return np.asarray(np.where(nlos, loss, 0.0))


@dataclass(frozen=True)
class LinkTable:
    """One RSU's median link, tabulated along the road for each lane.

    The engine looks the median received power up here instead of evaluating
    the path-loss model, the yagi's pattern and the geometry for every link in
    every tick. The grid is uniform in :math:`u = \\operatorname{asinh}((x - x_{tx})/L)`,
    so it is finest (spacing :math:`L\\,\\Delta u`) near the pole, where the
    pattern and the two-ray fringes change fastest, and coarse far away;
    values in between are linearly interpolated in :math:`u`.

    Measured interpolation error against :func:`mean_rx_power_dbm` over the
    shipped scenarios' roads with :math:`L` = 10 m, :math:`\\Delta u` = 0.002
    (a test keeps it): at most 0.02 dB for every model but ``two_ray``, whose
    interference nulls within about 10 m of the pole are off by up to 0.25 dB.

    Attributes
    ----------
    u0, du
        Grid origin and step in :math:`u` [-].
    scale_m
        :math:`L` [m].
    x_tx_m
        The RSU's position along the road [m].
    values
        Shape ``(lanes, points, 3)``: median received power [dBm], the LOS
        probability and the mean NLOSv blockage loss [dB] (TR 37.885 6.2.1;
        1 and 0 when the model has no blockage) at the 3-D distance.
    lanes_y_m
        Lateral position of each lane [m], shape ``(lanes,)``.
    """

    u0: float
    du: float
    scale_m: float
    x_tx_m: float
    values: FloatArray
    lanes_y_m: FloatArray


def link_table(
    channel: ChannelParams,
    tx: Transmitter,
    lanes_y_m: FloatArray,
    x_lo_m: float,
    x_hi_m: float,
    scale_m: float = 10.0,
    du: float = 0.002,
) -> LinkTable:
    """Tabulate the median link of ``tx`` for lanes ``lanes_y_m`` over [x_lo, x_hi] [m]."""
    if not x_hi_m > x_lo_m:
        raise ParameterError("x_hi_m", x_hi_m, f"> x_lo_m ({x_lo_m})")
    u0 = float(np.arcsinh((x_lo_m - tx.x_m) / scale_m)) - 2 * du
    u1 = float(np.arcsinh((x_hi_m - tx.x_m) / scale_m)) + 2 * du
    u = u0 + du * np.arange(int(np.ceil((u1 - u0) / du)) + 2)
    x = tx.x_m + scale_m * np.sinh(u)
    lanes = np.asarray(lanes_y_m, dtype=np.float64)
    values = np.empty((lanes.size, u.size, 3))
    block = channel.pathloss.model == "3gpp_highway" and channel.pathloss.blockage != "none"
    for k, y in enumerate(lanes):
        yy = np.full_like(x, y)
        values[k, :, 0] = mean_rx_power_dbm(channel, tx, x, yy)
        if block:
            d3 = np.hypot(np.hypot(x - tx.x_m, yy - tx.y_m), channel.rx_height_m - tx.height_m)
            values[k, :, 1] = highway_los_probability(d3)
            values[k, :, 2] = highway_blockage_mean_std_db(d3, channel.pathloss.blockage)[0]
        else:
            values[k, :, 1] = 1.0
            values[k, :, 2] = 0.0
    return LinkTable(u0=u0, du=du, scale_m=scale_m, x_tx_m=tx.x_m, values=values, lanes_y_m=lanes)


def blockage_std_db(channel: ChannelParams) -> float:
    """Standard deviation [dB] of the NLOSv blockage loss of the channel (0 without)."""
    if channel.pathloss.model != "3gpp_highway" or channel.pathloss.blockage == "none":
        return 0.0
    return float(highway_blockage_mean_std_db(np.ones(1), channel.pathloss.blockage)[1])


def radio_range_m(channel: ChannelParams, tx: Transmitter, y_m: float = 0.0) -> float:
    """Largest distance along the road [m] at which a frame can still be detected.

    The best case is taken: boresight gain on the envelope of the path loss,
    plus 4 sigma of shadowing and :data:`FADING_HEADROOM_DB` of fading when
    enabled. Links farther than this are skipped by the engine (their chance
    of a detected frame is below about 1e-5).
    """
    d = np.geomspace(1.0, 50_000.0, 4000)
    best_tx = Transmitter(
        x_m=0.0,
        y_m=0.0,
        height_m=tx.height_m,
        boresight_deg=0.0,
        tilt_deg=0.0,
        tx_power_dbm=tx.tx_power_dbm,
        tx_loss_db=tx.tx_loss_db,
        antenna=YagiPattern(
            gain_dbi=tx.antenna.gain_dbi,
            beamwidth_deg=360.0,
            vertical_beamwidth_deg=360.0,
            front_to_back_db=0.0,
            side_lobe_db=0.0,
        ),
    )
    p = mean_rx_power_dbm(channel, best_tx, d, np.full_like(d, abs(y_m - tx.y_m)))
    headroom = 4.0 * math.hypot(channel.shadowing_db, channel.site_shadowing_db) + (
        FADING_HEADROOM_DB if channel.fading.model != "none" else 0.0
    )
    ok = np.nonzero(p + headroom >= channel.detect_dbm)[0]
    if ok.size == 0:
        return 0.0
    return float(d[ok[-1]] * 1.02 + 1.0)
