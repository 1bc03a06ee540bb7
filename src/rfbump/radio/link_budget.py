"""The seed paper's link budget: eq. (3), (4), (5), Table II, and their inverses.

Free-space path loss (eq. 3, ITU-R P.525-4 eq. 4 in dB form):

.. math:: L_{fs}(d) = 20 \\log_{10}\\left(\\frac{4 \\pi d f}{c}\\right)

Received power (eq. 4):

.. math::
    P_{rx}(d) = P_{tx} + G_{tx} - L_{tx} + G_{rx} - L_{rx} - L_{o} - L_{fs}(d)

Link margin (eq. 5):

.. math:: M(d) = P_{rx}(d) - S_{rx}

Maximum range (where :math:`M = 0`) and the distance for a given received
power follow by inverting :math:`L_{fs}`:

.. math::
    d(P) = \\frac{c}{4 \\pi f}\\,
    10^{(P_{tx} + G_{tx} - L_{tx} + G_{rx} - L_{rx} - L_o - P)/20}

All powers in dBm, gains in dBi, losses in dB, distances in metres,
frequency in hertz. Functions accept a float or an array (any shape) for the
distance or power and return the same kind.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, ClassVar, TypeVar, cast

import numpy as np
import numpy.typing as npt

from rfbump import paper
from rfbump.errors import ParameterError

F = TypeVar("F", float, npt.NDArray[np.float64])

FREQ_RANGE_HZ = (1e6, 300e9)
"""Frequencies the free-space model is accepted for: 1 MHz to 300 GHz."""


def _ret(result: npt.NDArray[np.float64], like: F) -> F:
    if np.ndim(like) == 0:
        return cast(F, float(result))  # type: ignore[redundant-cast]
    return cast(F, result)  # type: ignore[redundant-cast]


def _check_distance(distance_m: float | npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    d = np.asarray(distance_m, dtype=np.float64)
    ok = np.isfinite(d) & (d > 0.0)
    if not np.all(ok):
        raise ParameterError("distance_m", float(d[~ok].ravel()[0]), "a finite number > 0 [m]")
    return d


def _check_freq(freq_hz: float) -> None:
    lo, hi = FREQ_RANGE_HZ
    if not math.isfinite(freq_hz) or not lo <= freq_hz <= hi:
        raise ParameterError("freq_hz", freq_hz, f"[{lo:g}, {hi:g}] Hz")


def fspl_db(distance_m: F, freq_hz: float = paper.FREQ_HZ) -> F:
    """Free-space path loss, the paper's eq. (3) [dB].

    .. math:: L_{fs} = 20 \\log_{10}(4 \\pi d f / c)

    Parameters
    ----------
    distance_m
        Distance between antennas :math:`d` [m], > 0; float or array (any shape).
    freq_hz
        Carrier frequency :math:`f` [Hz], 1 MHz to 300 GHz. Paper: 2.4 GHz.

    Returns
    -------
    float or ndarray
        Loss [dB], shape of ``distance_m``. 92.09 dB at 400 m and 2.4 GHz.

    Notes
    -----
    ITU-R P.525-4, eq. (4): :math:`L_{bf} = 32.4 + 20\\log f_{MHz} + 20\\log d_{km}`.
    This is the far-field formula; it is not meaningful within a few
    wavelengths (12.5 cm at 2.4 GHz) of the antenna.
    """
    _check_freq(freq_hz)
    d = _check_distance(distance_m)
    loss = 20.0 * np.log10(4.0 * math.pi * d * freq_hz / paper.SPEED_OF_LIGHT_MPS)
    return _ret(loss, distance_m)


def _check_finite(name: str, value: float) -> None:
    if not isinstance(value, int | float) or not math.isfinite(value):
        raise ParameterError(name, value, "a finite number")


@dataclass(frozen=True)
class LinkBudgetParams:
    """The paper's Table II: every term of the link budget, validated.

    Defaults are the rows of the paper's Table II, units corrected (see
    :mod:`rfbump.paper` for the table's unit slips). Every field can be overridden;
    construction raises :class:`~rfbump.errors.ParameterError` naming the
    field when a value is out of range.

    Attributes
    ----------
    freq_hz
        Carrier frequency [Hz], 1 MHz to 300 GHz. Table II: 2.4 GHz.
    tx_power_dbm
        RSU transmit power [dBm], -30 to 50. Table II: 10 dBm.
    tx_antenna_gain_dbi
        RSU antenna gain [dBi], -10 to 40. Table II: 15 dBi (yagi).
    tx_cable_loss_db
        Transmitter loss :math:`L_{tx}` (feeder, connectors) [dB], 0 to 30.
        Table II: 5 dB.
    rx_antenna_gain_dbi
        IVU antenna gain :math:`G_{rx}` [dBi], -10 to 40. Table II: 8 dBi.
    rx_cable_loss_db
        Receiver loss :math:`L_{rx}` [dB], 0 to 30. Table II: 5 dB.
    other_losses_db
        Miscellaneous loss :math:`L_M` (body, polarization, implementation)
        [dB], 0 to 60. Table II: 5 dB.
    rx_sensitivity_dbm
        IVU receive sensitivity [dBm], -150 to 0. Table II: -90 dBm.
    link_distance_m
        Design link distance [m], > 0. Table II / Table I: 400 m.
    """

    freq_hz: float = paper.FREQ_HZ
    tx_power_dbm: float = paper.TX_POWER_DBM
    tx_antenna_gain_dbi: float = paper.TX_ANTENNA_GAIN_DBI
    tx_cable_loss_db: float = paper.TX_LOSS_DB
    rx_antenna_gain_dbi: float = paper.RX_ANTENNA_GAIN_DBI
    rx_cable_loss_db: float = paper.RX_LOSS_DB
    other_losses_db: float = paper.MISC_LOSS_DB
    rx_sensitivity_dbm: float = paper.RX_SENSITIVITY_DBM
    link_distance_m: float = paper.MIN_LINK_RANGE_M

    # Allowed ranges, closed intervals: field -> (low, high).
    RANGES: ClassVar[dict[str, tuple[float, float]]] = {
        "tx_power_dbm": (-30.0, 50.0),
        "tx_antenna_gain_dbi": (-10.0, 40.0),
        "tx_cable_loss_db": (0.0, 30.0),
        "rx_antenna_gain_dbi": (-10.0, 40.0),
        "rx_cable_loss_db": (0.0, 30.0),
        "other_losses_db": (0.0, 60.0),
        "rx_sensitivity_dbm": (-150.0, 0.0),
    }

    def __post_init__(self) -> None:
        for f in fields(self):
            _check_finite(f.name, getattr(self, f.name))
        _check_freq(self.freq_hz)
        for name, (lo, hi) in self.RANGES.items():
            value = getattr(self, name)
            if not lo <= value <= hi:
                raise ParameterError(name, value, f"[{lo:g}, {hi:g}]")
        if self.link_distance_m <= 0.0:
            raise ParameterError("link_distance_m", self.link_distance_m, "> 0 [m]")

    @property
    def eirp_dbm(self) -> float:
        """Effective isotropic radiated power :math:`P_{tx} + G_{tx} - L_{tx}` [dBm]."""
        return self.tx_power_dbm + self.tx_antenna_gain_dbi - self.tx_cable_loss_db

    @property
    def net_gain_db(self) -> float:
        """Everything of eq. (4) but the path loss: EIRP + G_rx - L_rx - L_o [dBm]."""
        return (
            self.eirp_dbm
            + self.rx_antenna_gain_dbi
            - self.rx_cable_loss_db
            - (self.other_losses_db)
        )

    def with_(self, **changes: Any) -> LinkBudgetParams:
        """Return a copy with some fields changed (validated again)."""
        return replace(self, **changes)

    def to_dict(self) -> dict[str, float]:
        """The fields as a plain dict (for JSON and reports)."""
        return {k: float(v) for k, v in asdict(self).items()}


TABLE_II: LinkBudgetParams = LinkBudgetParams()
"""The paper's Table II: EIRP 20 dBm, -74.1 dBm and a 15.9 dB margin at 400 m."""


def rx_power_dbm(distance_m: F, params: LinkBudgetParams = TABLE_II) -> F:
    """Received power at the IVU, the paper's eq. (4) [dBm].

    .. math:: P_{rx} = P_{tx} + G_{tx} - L_{tx} + G_{rx} - L_{rx} - L_o - L_{fs}(d)

    Parameters
    ----------
    distance_m
        Distance [m], > 0; float or array (any shape).
    params
        The link budget terms (default: Table II).

    Returns
    -------
    float or ndarray
        Received power [dBm], shape of ``distance_m``. -74.1 dBm at 400 m.
    """
    loss = np.asarray(fspl_db(distance_m, params.freq_hz))
    return _ret(params.net_gain_db - loss, distance_m)


def link_margin_db(distance_m: F, params: LinkBudgetParams = TABLE_II) -> F:
    """Link margin, the paper's eq. (5): :math:`M = P_{rx}(d) - S_{rx}` [dB].

    Parameters
    ----------
    distance_m
        Distance [m], > 0; float or array.
    params
        The link budget terms (default: Table II).

    Returns
    -------
    float or ndarray
        Margin [dB]; 15.9 dB at 400 m with Table II (the paper prints 16 dB).
    """
    p = np.asarray(rx_power_dbm(distance_m, params))
    return _ret(p - params.rx_sensitivity_dbm, distance_m)


def distance_for_rx_power_m(power_dbm: F, params: LinkBudgetParams = TABLE_II) -> F:
    """Distance at which the received power equals ``power_dbm`` [m] (inverse of eq. 4).

    .. math:: d = \\frac{c}{4 \\pi f} 10^{(P_{net} - P)/20}

    where :math:`P_{net}` is eq. (4) without the path loss.

    Parameters
    ----------
    power_dbm
        Received power [dBm], finite; float or array (any shape).
    params
        The link budget terms (default: Table II).

    Returns
    -------
    float or ndarray
        Distance [m]; with Table II, -48 dBm is reached at 19.8 m and
        -40.03 dBm at 7.9 m.
    """
    p = np.asarray(power_dbm, dtype=np.float64)
    if not np.all(np.isfinite(p)):
        raise ParameterError("power_dbm", float(p[~np.isfinite(p)].ravel()[0]), "finite")
    scale = paper.SPEED_OF_LIGHT_MPS / (4.0 * math.pi * params.freq_hz)
    return _ret(scale * 10.0 ** ((params.net_gain_db - p) / 20.0), power_dbm)


def max_range_m(params: LinkBudgetParams = TABLE_II) -> float:
    """Distance at which the link margin reaches zero [m].

    .. math:: d_{max} = d(S_{rx}) = d_0 \\, 10^{M(d_0)/20}

    Returns
    -------
    float
        2.5 km with Table II (400 m times :math:`10^{15.9/20}`); the paper
        claims four kilometres.
    """
    return float(distance_for_rx_power_m(params.rx_sensitivity_dbm, params))
