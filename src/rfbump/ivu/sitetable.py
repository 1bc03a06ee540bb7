"""The site table: what an IVU knows about each RSU's radio before it hears it.

A commissioning survey (:mod:`rfbump.sim.survey`, or a real one written by
``rfbump survey``) measures, for every RSU, the mean RSSI a vehicle sees at
each along-road offset :math:`u` from the pole (positive past it in the
served direction), for the served direction and for the opposite one, and
the noise about that profile. :class:`SiteTables` holds those profiles for
the controller's compiled loop: on one uniform grid of :math:`u`
(:data:`U_FIRST_M` to :data:`U_LAST_M`, every :data:`U_STEP_M`), per RSU and
direction, the mean RSSI [dBm] and the standard deviation of that mean
[dB] (the survey's standard error, the spread between lanes and a floor),
and per RSU the noise about it:

- ``shadow_db``, ``decorrelation_m``: the part of a vehicle's deviation from
  the profile that is correlated along the road (Gudmundson's exponential
  model): its own shadowing, and the profile's own error (the spread of the
  survey's drives and lanes near the pole), which persists along the road
  just as shadowing does;
- ``fade_db``: the white part (fading), frame to frame;
- ``range_m``: how far before the pole the survey first heard the RSU,
  which bounds where a vehicle can be when it first hears it;
- ``fix_sd_m``, ``fix_speed_mps``: how well the RSU's marker places a pass,
  as the survey's own passes measured it, and at what speed (0: no marker
  surveyed; the IVU's design deviation applies).

Beyond what the survey covered the profile is extended with its own
far-field log-distance fit (and a wide deviation), so that every offset has
a model. An RSU missing from the table gets the *generic* model
(:func:`generic_model`): the paper's link budget with a yagi beside the road,
with deviations wide enough to cover the sites the site spec draws; its
zone is placed more conservatively for it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from rfbump import paper
from rfbump.errors import ParameterError

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: The profiles' grid in :math:`u` [m].
U_FIRST_M = -2400.0
U_LAST_M = 1200.0
U_STEP_M = 1.0
#: A profile's deviation never below this [dB], and this beyond what was surveyed.
SD_FLOOR_DB = 1.0
SD_EXTRAPOLATED_DB = 6.0
#: Fields of a profile in :attr:`SiteTables.tab`.
T_MEAN, T_SD = 0, 1
#: Columns of :attr:`SiteTables.noise`.
N_SHADOW, N_FADE, N_DECORR, N_RANGE, N_RANGE_BACK, N_FIX_SD, N_FIX_SPEED = range(7)
N_COLS = 7


def u_grid() -> FloatArray:
    """The offsets [m] of the profiles' points."""
    n = round((U_LAST_M - U_FIRST_M) / U_STEP_M) + 1
    return U_FIRST_M + U_STEP_M * np.arange(n)


@dataclass(frozen=True)
class SiteTables:
    """Every RSU's model, packed for the compiled controller.

    Attributes
    ----------
    ids
        RSU ids, shape ``(r,)``; row ``r`` of the tables belongs to ``ids[r]``.
        The last row is the generic model (id -1), used for any RSU not listed.
    tab
        Shape ``(r, 2, 2, points)``: [RSU, direction (0 served, 1 opposite),
        field (:data:`T_MEAN`, :data:`T_SD`), offset] [dBm, dB].
    noise
        Shape ``(r, N_COLS)``: shadowing [dB], fading [dB], decorrelation [m],
        range before the pole when first heard, served and opposite [m], the
        marker fix's surveyed deviation [m] and the survey's speed [m/s].
    """

    ids: IntArray
    tab: FloatArray
    noise: FloatArray

    def row_of(self, rsu_id: int) -> int:
        """The table row of ``rsu_id`` (the generic model's when unknown)."""
        hit = np.flatnonzero(self.ids[:-1] == rsu_id)
        return int(hit[0]) if hit.size else int(self.ids.shape[0] - 1)

    def __post_init__(self) -> None:
        r = self.ids.shape[0]
        if r < 1 or int(self.ids[-1]) != -1:
            raise ParameterError("SiteTables.ids", self.ids, "ending with the generic model (-1)")
        if self.tab.shape != (r, 2, 2, u_grid().size):
            raise ParameterError("SiteTables.tab", self.tab.shape, f"({r}, 2, 2, {u_grid().size})")
        if self.noise.shape != (r, N_COLS):
            raise ParameterError("SiteTables.noise", self.noise.shape, f"({r}, {N_COLS})")
        if not (np.isfinite(self.tab).all() and np.isfinite(self.noise).all()):
            raise ParameterError("SiteTables", "NaN", "finite profiles and noise")


def _log_model(u: FloatArray, a_dbm: float, n: float, h_m: float) -> FloatArray:
    return np.asarray(a_dbm - 10.0 * n * np.log10(np.hypot(u, max(h_m, 0.5))))


def _fill(
    u: FloatArray,
    mean: FloatArray,
    sd: FloatArray,
    grid: FloatArray,
    side: float,
    exponent: float,
    h_m: float,
) -> tuple[FloatArray, FloatArray]:
    """A surveyed profile on the full grid; gaps and ends from its far-field trend.

    ``side`` is the sign of :math:`u` on the far side that was approached
    from (-1: the served direction comes from negative :math:`u`).
    """
    ok = np.isfinite(mean)
    if ok.sum() < 2:
        raise ParameterError("profile", int(ok.sum()), "at least two surveyed points")
    m = np.interp(grid, u[ok], mean[ok])
    s = np.interp(grid, u[ok], np.where(np.isfinite(sd[ok]), sd[ok], SD_EXTRAPOLATED_DB))
    lo, hi = float(u[ok].min()), float(u[ok].max())
    # Far-field exponent against |u|: the surveyed level at each end, then log-distance.
    for end, beyond in ((lo, grid < lo), (hi, grid > hi)):
        if not beyond.any():
            continue
        level = float(np.interp(end, u[ok], mean[ok]))
        model = _log_model(grid[beyond], 0.0, exponent, h_m) - float(
            _log_model(np.array([end]), 0.0, exponent, h_m)[0]
        )
        m[beyond] = level + model
        s[beyond] = SD_EXTRAPOLATED_DB
    return m, np.maximum(s, SD_FLOOR_DB)


def model_from_survey(rsu: Any) -> tuple[FloatArray, FloatArray]:
    """One RSU's ``(tab (2, 2, points), noise (N_COLS,))`` from a survey's :class:`RsuSurvey`.

    Within what was surveyed, the profile's own error (the spread of the
    survey's drives and lanes) is correlated along the road, like shadowing:
    it goes into ``shadow_db`` (its RMS 300 m before to 100 m past the pole)
    and the table keeps the floor deviation there; beyond the survey, the
    extrapolation's wide deviation.
    """
    grid = u_grid()
    r = rsu
    h = math.hypot(r.lateral_m, r.geometry.height_m - 1.5)
    n = float(np.clip(r.exponent, 1.5, 4.5))
    tab = np.zeros((2, 2, grid.size))
    prof_err = []
    for d, prof in enumerate((r.served, r.opposite)):
        err = np.sqrt(
            np.nan_to_num(prof.se_db, nan=SD_EXTRAPOLATED_DB / 2) ** 2 + prof.lane_sd_db**2
        )
        near = np.isfinite(prof.rssi_dbm) & (prof.u_m > -300.0) & (prof.u_m < 100.0)
        if near.any():
            prof_err.append(float(np.sqrt(np.mean(err[near] ** 2))))
        if np.isfinite(prof.rssi_dbm).sum() < 2:
            if d == 0:
                raise ParameterError("survey", "empty", "a served profile")
            # Never heard from the other carriageway: the served lanes' profile (the
            # same places, a few metres farther), with a wide deviation.
            tab[1, 0] = tab[0, 0] - 3.0
            tab[1, 1] = 2.0 * SD_EXTRAPOLATED_DB
            continue
        floor = np.full(prof.u_m.size, SD_FLOOR_DB)
        mean, sd = _fill(prof.u_m, prof.rssi_dbm, floor, grid, -1.0 if d == 0 else 1.0, n, h)
        tab[d, 0], tab[d, 1] = mean, sd
    noise: FloatArray = np.zeros(N_COLS)
    perr = max(prof_err) if prof_err else 0.0
    noise[N_SHADOW] = max(math.hypot(float(r.shadow_db), perr), 0.5)
    noise[N_FADE] = max(float(r.fade_db), 0.5)
    noise[N_DECORR] = float(np.clip(r.decorrelation_m, 2.0, 300.0))
    noise[N_RANGE] = max(float(r.range_m), 50.0)
    opp = r.opposite
    heard = opp.u_m[np.isfinite(opp.rssi_dbm) & (opp.u_m > 0)]
    noise[N_RANGE_BACK] = float(heard.max()) if heard.size else noise[N_RANGE] / 4
    fix_sd = float(getattr(r, "marker_sd_m", math.nan))
    noise[N_FIX_SD] = fix_sd if math.isfinite(fix_sd) else 0.0
    noise[N_FIX_SPEED] = max(float(getattr(r, "speed_mps", 13.9)), 1.0)
    return tab, noise


def generic_model() -> tuple[FloatArray, FloatArray]:
    """The model of an RSU the table does not list: the paper's link budget, beside the road.

    Free-space path loss from the paper's Table II budget (10 dBm, 15 dBi, the
    receive side), a 20-degree yagi 6 m off the lane aimed back down the road
    (its peak some 20-35 m before the pole, 20 dB front to back), and wide
    deviations (8 dB about the profile, 6 dB of shadowing over 20 m, 5 dB of
    fading): enough to place a zone of a site nobody surveyed, conservatively.
    """
    from rfbump.radio.antenna import YagiPattern
    from rfbump.radio.channel import ChannelParams, Transmitter, mean_rx_power_dbm

    grid = u_grid()
    ch = ChannelParams()
    tx = Transmitter(x_m=0.0, y_m=-7.75, height_m=5.0, antenna=YagiPattern())
    tab = np.zeros((2, 2, grid.size))
    tab[0, 0] = mean_rx_power_dbm(ch, tx, grid, np.full(grid.size, -1.75))
    back = Transmitter(x_m=0.0, y_m=-7.75, height_m=5.0, antenna=YagiPattern())
    tab[1, 0] = mean_rx_power_dbm(ch, back, grid, np.full(grid.size, 1.75))
    tab[:, 1] = 8.0
    noise: FloatArray = np.zeros(N_COLS)
    noise[N_SHADOW], noise[N_FADE], noise[N_DECORR] = 6.0, 5.0, 20.0
    # Heard from as far as the budget reaches, with room for a strong site.
    noise[N_RANGE] = 2000.0
    noise[N_RANGE_BACK] = 600.0
    noise[N_FIX_SD] = 0.0
    noise[N_FIX_SPEED] = 13.9
    _ = paper  # the budget's figures come through ChannelParams' defaults (paper.py)
    return tab, noise


def build(models: Sequence[tuple[int, FloatArray, FloatArray]]) -> SiteTables:
    """Pack ``(rsu_id, tab, noise)`` models, the generic one appended last."""
    gtab, gnoise = generic_model()
    ids = np.array([m[0] for m in models] + [-1], dtype=np.int64)
    if len(set(ids.tolist())) != ids.size or (ids[:-1] < 0).any():
        raise ParameterError("SiteTables.ids", ids[:-1].tolist(), "unique, non-negative")
    tab = np.stack([m[1] for m in models] + [gtab])
    noise = np.stack([m[2] for m in models] + [gnoise])
    return SiteTables(ids=ids, tab=np.ascontiguousarray(tab), noise=np.ascontiguousarray(noise))


def from_survey(survey: Any) -> SiteTables:
    """The site tables of every RSU of a survey (:class:`rfbump.sim.survey.SiteSurvey`)."""
    models = []
    for r in survey.rsus:
        if r.frames <= 0:
            continue
        tab, noise = model_from_survey(r)
        models.append((int(r.geometry.rsu_id), tab, noise))
    return build(models)


def generic_only() -> SiteTables:
    """Tables that know no RSU: every RSU gets the generic model."""
    return build([])
