"""A commissioning survey: a few drives through a site, and the site table fitted from them.

What an engineer with a laptop does when an RSU is commissioned: drive each
lane of the road a few times in both directions with a receiver and a
survey-grade GNSS (about a metre of error), log every beacon heard (RSSI,
whether it decoded) against where the car was, and fit from that log alone
the table the IVUs will use for this site.

:func:`drive_survey` does the driving in the simulator (the full noise
model: shadowing, fading, blockage, frame errors; exempt survey vehicles at
a steady speed, one per lane and direction and drive) and returns a
:class:`SurveyLog`: the frames, where the survey car says it was, and the
RSUs' positions as surveyed (pole, height and zone: measured, with their own
errors). :func:`fit_survey` turns a log into a :class:`SiteSurvey` and reads
nothing else: no channel model, no shadowing or fading parameter, no exact
lane offset. Per RSU it fits

- the *profile*: mean RSSI against the along-road offset from the pole
  (:math:`u`, positive past it in the served direction), a kernel mean 1 m
  wide at the pole and up to 15 m far from it, on bins 1 m apart near the
  pole and 10 m far from it, for the served direction and for the opposite
  one, with each bin's standard error, the spread between lanes and the
  share of the frames expected there that were heard;
- a log-distance fit :math:`r = A - 10 n \\log_{10} d` over the far field
  (40-500 m before the pole), :math:`d` the 3-D distance from the surveyed
  pole to the lane driven;
- the noise about the profile: its variance split, from the residuals'
  autocovariance along each drive, into a part correlated along the road
  (:math:`\\sigma_s^2 e^{-\\Delta/d_c}`: the traffic's own shadowing) and a
  white part (fading), corrected for the profile being the mean of the
  drives themselves (a residual of :math:`D` drives keeps
  :math:`(D-1)/D` of their own variance);
- where the served profile peaks, and how far before the pole frames were
  first heard.

:func:`survey_error` compares a survey with the simulator's truth; it is for
reporting how good a survey is, and nothing the IVU gets goes through it.
"""

from __future__ import annotations

import math
import pathlib
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from rfbump.errors import ScenarioError
from rfbump.physics.vehicle import VehicleClass
from rfbump.sim.scenario import FlowSpec, Scenario

FloatArray = npt.NDArray[np.float64]

#: The survey car's steady speed [km/h].
SURVEY_SPEED_KMH = 50.0
#: Survey-grade GNSS: a bias per drive and white noise per fix [m] (one sigma).
GNSS_BIAS_M = 0.7
GNSS_NOISE_M = 0.3
#: The poles' and zones' positions as surveyed: error per coordinate [m].
POLE_ERROR_M = 0.5
HEIGHT_ERROR_M = 0.2
#: Far-field window of the log-distance fit, before the pole [m].
FIT_NEAR_M = 40.0
FIT_FAR_M = 500.0
#: A bin needs this many effective frames (of its kernel) to have a mean.
MIN_FRAMES = 3.0
#: Lags of the residual autocovariance fit [m].
LAG_MAX_M = 120.0


def bin_edges() -> FloatArray:
    """Edges of the profile's bins in :math:`u` [m]: 1 m near the pole, 10 m far from it."""
    parts = [
        np.arange(-2000.0, -300.0, 10.0),
        np.arange(-300.0, -100.0, 5.0),
        np.arange(-100.0, -30.0, 2.0),
        np.arange(-30.0, 30.0, 1.0),
        np.arange(30.0, 100.0, 2.0),
        np.arange(100.0, 300.0, 5.0),
        np.arange(300.0, 2000.0 + 1e-9, 10.0),
    ]
    return np.concatenate(parts)


@dataclass(frozen=True)
class RsuGeometry:
    """An RSU and its zone as the survey measured them (road axis [m])."""

    rsu_id: int
    carriageway: int
    pole_x_m: float
    pole_y_m: float
    height_m: float
    zone_offset_m: float
    zone_length_m: float
    zone_speed_kmh: float
    marker_x_m: float = math.nan  # the RSU's marker, as surveyed (NaN: none)


@dataclass(frozen=True)
class SurveyLog:
    """Everything a survey recorded.

    ``frames`` columns, shape ``(k,)`` each: ``drive`` (the survey car),
    ``time_s``, ``x_m`` (its position as its GNSS gave it), ``lane_y_m``
    (the lane it drove), ``direction`` (+1 forward, -1 reverse), ``rsu_id``,
    ``rssi_dbm``, ``decoded``. ``markers``: every pass the survey car's own
    marker detector confirmed: ``drive``, ``rsu_id``, ``x_m`` (where the fix
    put the car, as its GNSS gave it), ``direction``.
    """

    site: str
    frames: Mapping[str, npt.NDArray[Any]]
    rsus: tuple[RsuGeometry, ...]
    drives: int
    speed_mps: float
    beacon_rate_hz: float
    markers: Mapping[str, npt.NDArray[Any]] = field(default_factory=dict)


@dataclass(frozen=True)
class Profile:
    """Mean RSSI against the offset from the pole, per bin (NaN: too few frames)."""

    u_m: FloatArray
    rssi_dbm: FloatArray
    se_db: FloatArray
    lane_sd_db: FloatArray
    frames: npt.NDArray[np.int64]
    heard: FloatArray

    def at(self, u_m: FloatArray) -> FloatArray:
        """The profile interpolated at ``u_m`` (NaN outside the bins that have a mean)."""
        ok = np.isfinite(self.rssi_dbm)
        if ok.sum() < 2:
            return np.full(np.shape(u_m), np.nan)
        return np.asarray(
            np.interp(u_m, self.u_m[ok], self.rssi_dbm[ok], left=np.nan, right=np.nan)
        )


@dataclass(frozen=True)
class RsuSurvey:
    """One RSU's table: geometry, profiles, fit and noise."""

    geometry: RsuGeometry
    served: Profile
    opposite: Profile
    served_lanes: tuple[Profile, ...]
    rssi_1m_dbm: float
    exponent: float
    fit_sigma_db: float
    lateral_m: float
    sigma_db: float
    shadow_db: float
    fade_db: float
    decorrelation_m: float
    peak_u_m: float
    peak_dbm: float
    range_m: float
    frames: int
    marker_sd_m: float = math.nan  # a marker fix's deviation, surveyed (NaN: no marker)
    marker_passes: int = 0
    speed_mps: float = SURVEY_SPEED_KMH / 3.6  # the survey car's speed


@dataclass(frozen=True)
class SiteSurvey:
    """A site's table: one :class:`RsuSurvey` per RSU."""

    site: str
    drives: int
    rsus: tuple[RsuSurvey, ...]

    def rsu(self, rsu_id: int) -> RsuSurvey:
        for r in self.rsus:
            if r.geometry.rsu_id == rsu_id:
                return r
        raise KeyError(rsu_id)


# --- driving -------------------------------------------------------------------------


def drive_survey(
    scenario: Scenario,
    drives: int = 3,
    seed: int = 0,
    speed_kmh: float = SURVEY_SPEED_KMH,
) -> SurveyLog:
    """Drive the site ``drives`` times down every lane, both ways, and log every frame.

    The survey cars are exempt (never limited) and keep ``speed_kmh``; their
    radio draws come from ``seed``, not the scenario's, so they are other
    vehicles than any of a run's. Positions are logged with a survey-grade
    GNSS's error (:data:`GNSS_BIAS_M` per drive, :data:`GNSS_NOISE_M` per
    fix) and the RSUs' positions with :data:`POLE_ERROR_M`.
    """
    from rfbump.sim import engine

    if not (1 <= drives <= 50):
        raise ScenarioError(f"{drives} drives is out of range: allowed [1, 50]", key="drives")
    if not (5.0 <= speed_kmh <= 130.0):
        raise ScenarioError(f"{speed_kmh} km/h is out of range: allowed [5, 130]", key="speed")
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(0x5E,)))
    nf, nr = len(scenario.lanes_forward_m), len(scenario.lanes_reverse_m)
    n = drives * (nf + nr)
    classes = dict(scenario.classes)
    classes["survey"] = VehicleClass(
        "survey",
        exempt=True,
        speed_mean_kmh=speed_kmh,
        speed_std_kmh=0.0,
        speed_min_kmh=speed_kmh,
        speed_max_kmh=speed_kmh,
    )
    flow = FlowSpec(share=1.0, flow_vph=60.0, min_headway_s=1.0, mix=(("survey", 1.0),))
    v = speed_kmh / 3.6
    survey = replace(
        scenario,
        seed=int(rng.integers(0, 2**62)),
        vehicles=n,
        classes=classes,
        forward=replace(flow, share=nf / (nf + nr)),
        reverse=replace(flow, share=nr / (nf + nr)),
        max_time_s=min(scenario.road_length_m / v + 10.0, 1e6),
        ivu={"calibration": "none"},
    )
    res = engine.run(
        survey, engine.RunOptions(independent=True, trace_vehicles=-1, record_frames=True)
    )
    fr = res.frames or {k: np.zeros(0) for k in engine.FRAME_KEYS}
    lanes = engine.scenario_lanes(scenario)
    vehicle = np.asarray(fr["vehicle"], dtype=np.int64)
    bias = rng.normal(0.0, GNSS_BIAS_M, n)
    x = np.asarray(fr["x_m"], dtype=np.float64) + bias[vehicle]
    x = x + rng.normal(0.0, GNSS_NOISE_M, x.size)
    frames = {
        "drive": vehicle,
        "time_s": np.asarray(fr["time_s"], dtype=np.float64),
        "x_m": x,
        "lane_y_m": lanes[np.asarray(fr["lane"], dtype=np.int64)] if vehicle.size else np.zeros(0),
        "direction": np.asarray(fr["direction"], dtype=np.int64),
        "rsu_id": np.asarray(fr["rsu_id"], dtype=np.int64),
        "rssi_dbm": np.asarray(fr["rssi_dbm"], dtype=np.float64),
        "decoded": np.asarray(fr["decoded"], dtype=np.bool_),
    }
    markers = _marker_passes(res.traces, np.asarray(res.direction), bias, rng)
    geoms = []
    for r in scenario.rsus:
        if not r.enabled:
            continue
        mx = r.marker_x_m
        geoms.append(
            RsuGeometry(
                rsu_id=r.rsu_id,
                carriageway=r.carriageway,
                pole_x_m=r.tx.x_m + float(rng.normal(0.0, POLE_ERROR_M)),
                pole_y_m=r.tx.y_m + float(rng.normal(0.0, POLE_ERROR_M)),
                height_m=max(r.tx.height_m + float(rng.normal(0.0, HEIGHT_ERROR_M)), 0.1),
                zone_offset_m=r.payload_offset_m,
                zone_length_m=r.zone_length_m,
                zone_speed_kmh=r.zone_speed_kmh,
                marker_x_m=mx + float(rng.normal(0.0, POLE_ERROR_M)) if math.isfinite(mx) else mx,
            )
        )
    return SurveyLog(
        site=scenario.name,
        frames=frames,
        rsus=tuple(geoms),
        drives=drives,
        speed_mps=v,
        beacon_rate_hz=float(scenario.channel.beacon_rate_hz),
        markers=markers,
    )


def _marker_passes(
    traces: Mapping[str, npt.NDArray[Any]] | None,
    travel: npt.NDArray[Any],
    bias: FloatArray,
    rng: np.random.Generator,
) -> dict[str, npt.NDArray[Any]]:
    """The survey cars' confirmed marker passes, where their GNSS put them.

    Only the passes of each RSU's marker itself; a group's lead marker (its
    frames say so) is not surveyed.
    """
    keys = ("drive", "rsu_id", "x_m", "direction")
    if not traces or "marker_rsu" not in traces:
        return {k: np.zeros(0) for k in keys}
    lead = np.asarray(traces["marker_lead"], dtype=np.bool_)
    sel = np.flatnonzero((np.asarray(traces["marker_rsu"]) >= 0) & ~lead)
    drive = np.asarray(traces["vehicle"], dtype=np.int64)[sel]
    x = np.asarray(traces["marker_x_m"], dtype=np.float64)[sel] + bias[drive]
    return {
        "drive": drive,
        "rsu_id": np.asarray(traces["marker_rsu"], dtype=np.int64)[sel],
        "x_m": x + rng.normal(0.0, GNSS_NOISE_M, x.size),
        "direction": np.asarray(travel, dtype=np.int64)[drive],
    }


def marker_sd_m(errors_m: FloatArray) -> float:
    """A marker fix's deviation from the survey's passes: an upper 80 % bound (NaN: < 2 passes).

    The passes' mean square (their bias included: the marker's surveyed
    place is off for every vehicle alike) less the survey car's own GNSS
    error (bias and noise), as :math:`\\sigma^2 \\le n s^2 / \\chi^2_{n, 0.2}`:
    from a handful of passes the deviation is known only that well.
    """
    from scipy.stats import chi2

    e = np.asarray(errors_m, dtype=np.float64)
    e = e[np.isfinite(e)]
    if e.size < 2:
        return math.nan
    ms = max(float(np.mean(e * e)) - GNSS_BIAS_M**2 - GNSS_NOISE_M**2, 0.0)
    return math.sqrt(e.size * ms / float(chi2.ppf(0.2, e.size)))


# --- fitting -------------------------------------------------------------------------


def bandwidth_m(u_m: FloatArray) -> FloatArray:
    """The profile's smoothing bandwidth at offset ``u_m`` [m]: 1 m at the pole, 4 % beyond 25 m."""
    return np.asarray(np.clip(0.04 * np.abs(u_m), 1.0, 15.0))


def _smooth(u: FloatArray, r: FloatArray, centres: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Gaussian-kernel mean of ``r`` at ``centres`` (bandwidth :func:`bandwidth_m`); and n_eff."""
    order = np.argsort(u, kind="stable")
    us, rs = u[order], r[order]
    bw = bandwidth_m(centres)
    lo = np.searchsorted(us, centres - 3.0 * bw)
    hi = np.searchsorted(us, centres + 3.0 * bw)
    mean = np.full(centres.size, np.nan)
    neff = np.zeros(centres.size)
    for k in range(centres.size):
        if hi[k] <= lo[k]:
            continue
        w = np.exp(-0.5 * ((us[lo[k] : hi[k]] - centres[k]) / bw[k]) ** 2)
        sw = w.sum()
        mean[k] = float(w @ rs[lo[k] : hi[k]]) / sw
        neff[k] = sw * sw / float(w @ w)
    return mean, neff


def _profile(
    u: FloatArray,
    rssi: FloatArray,
    drive: npt.NDArray[np.int64],
    lane: FloatArray,
    expected_per_m: float,
    edges: FloatArray,
) -> Profile:
    """The profile of one direction of one RSU: kernel means at the bins' centres.

    Each bin's value is a Gaussian-kernel mean of the frames around its centre
    (:func:`bandwidth_m`: 1 m near the pole, where the pattern changes within
    metres, widening to 15 m far out); a bin needs :data:`MIN_FRAMES`
    effective frames. Its standard error comes from the spread of the drives'
    own kernel means, the lanes' spread from the lanes' means.
    """
    centres = 0.5 * (edges[:-1] + edges[1:])
    nb = centres.size
    idx = np.searchsorted(edges, u, side="right") - 1
    inside = (idx >= 0) & (idx < nb)
    count = np.bincount(idx[inside], minlength=nb).astype(np.int64)
    mean, neff = _smooth(u, rssi, centres)
    mean = np.where(neff >= MIN_FRAMES, mean, np.nan)

    def spread(groups: npt.NDArray[Any]) -> tuple[FloatArray, npt.NDArray[np.int64]]:
        keys = np.unique(groups)
        if keys.size < 2:
            return np.zeros(nb), np.full(nb, keys.size, dtype=np.int64)
        means = np.full((keys.size, nb), np.nan)
        for k, g in enumerate(keys):
            sel = groups == g
            m, ne = _smooth(u[sel], rssi[sel], centres)
            means[k] = np.where(ne >= 1.0, m, np.nan)
        have = np.isfinite(means).sum(axis=0)
        filled = np.where(np.isfinite(means), means, 0.0)
        mu = filled.sum(axis=0) / np.maximum(have, 1)
        ss = (np.where(np.isfinite(means), means - mu[None, :], 0.0) ** 2).sum(axis=0)
        return np.sqrt(ss / np.maximum(have - 1, 1)), have

    sd, have = spread(drive)
    se = np.where(have > 1, sd / np.sqrt(np.maximum(have, 1)), np.nan)
    lane_sd, nl = spread(lane)
    lane_sd = np.where(nl > 1, lane_sd * np.sqrt(np.maximum(nl - 1, 0) / np.maximum(nl, 1)), 0.0)
    width = np.diff(edges)
    heard = np.clip(count / np.maximum(expected_per_m * width, 1e-9), 0.0, 1.0)
    return Profile(
        u_m=centres,
        rssi_dbm=mean,
        se_db=se,
        lane_sd_db=lane_sd,
        frames=count,
        heard=heard,
    )


def _noise(
    u: FloatArray,
    resid: FloatArray,
    drive: npt.NDArray[np.int64],
    lane: FloatArray,
    drives: int,
) -> tuple[float, float, float]:
    """(shadowing sigma, fading sigma, decorrelation) from the residuals' autocovariance."""
    total_var = float(np.var(resid)) if resid.size > 3 else 0.0
    step = 2.0
    nlag = int(LAG_MAX_M / step)
    sums = np.zeros(nlag + 1)
    counts = np.zeros(nlag + 1)
    for d in np.unique(drive):
        for y in np.unique(lane[drive == d]):
            sel = (drive == d) & (lane == y)
            order = np.argsort(u[sel])
            uu, rr = u[sel][order], resid[sel][order]
            if uu.size < 4:
                continue
            # Pairs of frames within LAG_MAX_M of each other, binned by separation.
            for k in range(1, min(uu.size, 400)):
                lag = uu[k:] - uu[:-k]
                b = np.floor(lag / step + 0.5).astype(np.int64)
                keep = b <= nlag
                if not keep.any():
                    break
                np.add.at(sums, b[keep], rr[k:][keep] * rr[:-k][keep])
                np.add.at(counts, b[keep], 1.0)
    cov = np.where(counts > 20, sums / np.maximum(counts, 1), np.nan)
    lags = np.arange(nlag + 1) * step
    use = np.isfinite(cov) & (lags > 0) & (cov > 0)
    corr_share = (drives / (drives - 1.0)) if drives > 1 else 1.0
    if use.sum() >= 3 and total_var > 0:
        c0 = cov[use][0]
        strong = use & (cov > 0.2 * c0)
        if strong.sum() >= 2:
            slope, icpt = np.polyfit(lags[strong], np.log(cov[strong]), 1)
            dc = float(np.clip(-1.0 / slope, 1.0, 1000.0)) if slope < 0 else 1000.0
            shadow_var = float(min(np.exp(icpt), total_var))
        else:
            dc, shadow_var = step, 0.0
    else:
        dc, shadow_var = 20.0, 0.0
    fade_var = max(total_var - shadow_var, 0.0)
    return (
        math.sqrt(shadow_var * corr_share),
        math.sqrt(fade_var * corr_share),
        dc,
    )


def fit_survey(log: SurveyLog) -> SiteSurvey:
    """The site table from a survey log alone (see the module docstring)."""
    edges = bin_edges()
    fr = log.frames
    rsu_id = np.asarray(fr["rsu_id"], dtype=np.int64)
    out = []
    for g in log.rsus:
        sel = rsu_id == g.rsu_id
        x = np.asarray(fr["x_m"], dtype=np.float64)[sel]
        u = (x - g.pole_x_m) * g.carriageway
        rssi = np.asarray(fr["rssi_dbm"], dtype=np.float64)[sel]
        drive = np.asarray(fr["drive"], dtype=np.int64)[sel]
        lane = np.asarray(fr["lane_y_m"], dtype=np.float64)[sel]
        served = np.asarray(fr["direction"], dtype=np.int64)[sel] == g.carriageway
        # Frames expected per metre by one car in one lane, times the cars of each direction.
        per_car = log.beacon_rate_hz / max(log.speed_mps, 0.1)
        lanes_s = np.unique(
            np.asarray(fr["lane_y_m"])[np.asarray(fr["direction"]) == g.carriageway]
        )
        lanes_o = np.unique(
            np.asarray(fr["lane_y_m"])[np.asarray(fr["direction"]) == -g.carriageway]
        )
        prof_s = _profile(
            u[served], rssi[served], drive[served], lane[served],
            per_car * log.drives * max(lanes_s.size, 1), edges,
        )  # fmt: skip
        prof_o = _profile(
            u[~served], rssi[~served], drive[~served], lane[~served],
            per_car * log.drives * max(lanes_o.size, 1), edges,
        )  # fmt: skip
        lanes_prof = []
        for y in np.unique(lane[served]):
            one = served & (lane == y)
            lanes_prof.append(
                _profile(u[one], rssi[one], drive[one], lane[one], per_car * log.drives, edges)
            )
        lateral = float(np.mean(np.abs(lane[served] - g.pole_y_m))) if served.any() else 5.0
        h = math.hypot(lateral, g.height_m - 1.5)
        far = served & (u <= -FIT_NEAR_M) & (u >= -FIT_FAR_M)
        a, n, fit_sd = -40.0, 2.0, 6.0
        if far.sum() >= 10:
            d = np.hypot(u[far], h)
            design = np.column_stack([np.ones(far.sum()), -10.0 * np.log10(d)])
            coef, *_ = np.linalg.lstsq(design, rssi[far], rcond=None)
            a, n = float(coef[0]), float(np.clip(coef[1], 1.0, 6.0))
            fit_sd = float(np.std(rssi[far] - (a - 10.0 * n * np.log10(d))))
        if served.sum() >= 10:
            resid = rssi[served] - prof_s.at(u[served])
            okr = np.isfinite(resid)
            shadow, fade, dc = _noise(
                u[served][okr], resid[okr], drive[served][okr], lane[served][okr], log.drives
            )
            sigma = float(np.std(resid[okr])) if okr.any() else 6.0
        else:
            shadow, fade, dc, sigma = 0.0, 0.0, 20.0, 6.0
        okp = np.isfinite(prof_s.rssi_dbm) & (prof_s.u_m > -150.0) & (prof_s.u_m < 50.0)
        if okp.any():
            k = int(np.argmax(np.where(okp, prof_s.rssi_dbm, -np.inf)))
            peak_u, peak_db = float(prof_s.u_m[k]), float(prof_s.rssi_dbm[k])
        else:
            peak_u, peak_db = 0.0, math.nan
        before = u[served][u[served] < 0]
        mk = log.markers
        m_sd, m_n = math.nan, 0
        if mk and np.asarray(mk["rsu_id"]).size and math.isfinite(g.marker_x_m):
            one = (np.asarray(mk["rsu_id"]) == g.rsu_id) & (
                np.asarray(mk["direction"]) == g.carriageway
            )
            err = (np.asarray(mk["x_m"], dtype=np.float64)[one] - g.marker_x_m) * g.carriageway
            m_sd, m_n = marker_sd_m(err), int(one.sum())
        out.append(
            RsuSurvey(
                geometry=g,
                served=prof_s,
                opposite=prof_o,
                served_lanes=tuple(lanes_prof),
                rssi_1m_dbm=a,
                exponent=n,
                fit_sigma_db=fit_sd,
                lateral_m=lateral,
                sigma_db=sigma,
                shadow_db=shadow,
                fade_db=fade,
                decorrelation_m=dc,
                peak_u_m=peak_u,
                peak_dbm=peak_db,
                range_m=float(-before.min()) if before.size else 0.0,
                frames=int(sel.sum()),
                marker_sd_m=m_sd,
                marker_passes=m_n,
                speed_mps=log.speed_mps,
            )
        )
    return SiteSurvey(site=log.site, drives=log.drives, rsus=tuple(out))


def survey_site(
    scenario: Scenario, drives: int = 3, seed: int = 0, speed_kmh: float = SURVEY_SPEED_KMH
) -> SiteSurvey:
    """:func:`drive_survey` then :func:`fit_survey`."""
    return fit_survey(drive_survey(scenario, drives=drives, seed=seed, speed_kmh=speed_kmh))


# --- truth, for reporting only ---------------------------------------------------------


def survey_error(survey: SiteSurvey, scenario: Scenario) -> dict[str, float]:
    """How far a survey is from the simulator's truth (reporting only; the IVU never sees this).

    Per RSU, then the worst over RSUs: the RMS error of the served profile
    against the true mean RSSI (median link plus the site's fixed shadowing,
    averaged over the served lanes) over the bins 300 m before to 50 m past
    the pole; the error of the peak's offset; of the noise figures against
    the channel's (traffic shadowing, decorrelation).
    """
    from rfbump.radio.channel import mean_rx_power_dbm
    from rfbump.sim.engine import scenario_lanes, site_field

    ch = scenario.channel
    lanes = scenario_lanes(scenario)
    field, x0, step = site_field(scenario, lanes, -100.0, scenario.road_length_m + 100.0)
    worst = {
        "profile_rms_db": 0.0,
        "peak_error_m": 0.0,
        "shadow_error_db": 0.0,
        "decorrelation_error_m": 0.0,
    }
    by_id = {r.rsu_id: (i, r) for i, r in enumerate(scenario.rsus)}
    for rs in survey.rsus:
        i, spec = by_id[rs.geometry.rsu_id]
        own = scenario.lanes_forward_m if spec.carriageway > 0 else scenario.lanes_reverse_m
        u = rs.served.u_m
        x = spec.tx.x_m + spec.carriageway * u
        truth = np.zeros(u.size)
        for y in own:
            k = int(np.searchsorted(lanes, y))
            m = np.asarray(mean_rx_power_dbm(ch, spec.tx, x, np.full(x.size, y)))
            if field.shape[2] > 1:
                m = m + np.interp(x, x0 + step * np.arange(field.shape[2]), field[i, k])
            truth += m / len(own)
        sel = np.isfinite(rs.served.rssi_dbm) & (u > -300.0) & (u < 50.0)
        if sel.any():
            rms = float(np.sqrt(np.mean((rs.served.rssi_dbm[sel] - truth[sel]) ** 2)))
            worst["profile_rms_db"] = max(worst["profile_rms_db"], rms)
            near = (u > -150.0) & (u < 50.0)
            tk = int(np.argmax(np.where(near, truth, -np.inf)))
            worst["peak_error_m"] = max(worst["peak_error_m"], abs(rs.peak_u_m - float(u[tk])))
        worst["shadow_error_db"] = max(
            worst["shadow_error_db"], abs(rs.shadow_db - ch.shadowing_db)
        )
        worst["decorrelation_error_m"] = max(
            worst["decorrelation_error_m"], abs(rs.decorrelation_m - ch.decorrelation_m)
        )
    return worst


# --- the site table as TOML ------------------------------------------------------------

_PROFILE_KEYS = ("u_m", "rssi_dbm", "se_db", "lane_sd_db", "frames", "heard")
_SCALARS = (
    "rssi_1m_dbm",
    "exponent",
    "fit_sigma_db",
    "lateral_m",
    "sigma_db",
    "shadow_db",
    "fade_db",
    "decorrelation_m",
    "peak_u_m",
    "peak_dbm",
    "range_m",
    "frames",
)


def _profile_mapping(p: Profile) -> dict[str, Any]:
    # Every bin with a level, those the smoothing filled beside the driven ones
    # included: the site table read back from the file is the one fitted in memory.
    keep = np.isfinite(np.asarray(p.rssi_dbm))
    return {
        k: [int(v) if k == "frames" else float(v) for v in np.asarray(getattr(p, k))[keep]]
        for k in _PROFILE_KEYS
    }


def survey_mapping(s: SiteSurvey) -> dict[str, Any]:
    """The site table as a TOML-ready mapping (:func:`parse_survey` reads it back)."""
    rsus = []
    for r in s.rsus:
        g = r.geometry
        entry: dict[str, Any] = {
            "id": g.rsu_id,
            "carriageway": "forward" if g.carriageway > 0 else "reverse",
            "pole_x_m": g.pole_x_m,
            "pole_y_m": g.pole_y_m,
            "height_m": g.height_m,
            "zone_offset_m": g.zone_offset_m,
            "zone_length_m": g.zone_length_m,
            "zone_speed_kmh": g.zone_speed_kmh,
        }
        if math.isfinite(g.marker_x_m):
            entry["marker_x_m"] = g.marker_x_m
        for k in _SCALARS:
            v = getattr(r, k)
            entry[k] = int(v) if k == "frames" else float(v)
        if math.isfinite(r.marker_sd_m):
            entry["marker_sd_m"] = r.marker_sd_m
            entry["marker_passes"] = r.marker_passes
        entry["speed_mps"] = r.speed_mps
        entry["served"] = _profile_mapping(r.served)
        entry["opposite"] = _profile_mapping(r.opposite)
        entry["served_lanes"] = [_profile_mapping(p) for p in r.served_lanes]
        rsus.append(entry)
    return {"site": s.site, "drives": s.drives, "rsus": rsus}


def _parse_profile(t: Any, source: str, where: str) -> Profile:
    if not isinstance(t, Mapping):
        raise ScenarioError("expected a table", file=source, key=where)
    arrays: dict[str, Any] = {}
    n = None
    for k in _PROFILE_KEYS:
        v = t.get(k)
        if not isinstance(v, list):
            raise ScenarioError("expected a list of numbers", file=source, key=f"{where}.{k}")
        try:
            a = np.asarray(v, dtype=np.int64 if k == "frames" else np.float64)
        except (TypeError, ValueError) as exc:
            raise ScenarioError(
                "expected a list of numbers", file=source, key=f"{where}.{k}"
            ) from exc
        if n is None:
            n = a.size
        if a.ndim != 1 or a.size != n:
            raise ScenarioError(f"expected {n} values", file=source, key=f"{where}.{k}")
        arrays[k] = a
    return Profile(**arrays)


def parse_survey(data: Mapping[str, Any], source: str = "<survey>") -> SiteSurvey:
    """Validate a site table read from TOML."""
    try:
        site = str(data["site"])
        drives = int(data["drives"])
        rsus = []
        for i, e in enumerate(data["rsus"]):
            where = f"rsus[{i}]"
            geom = RsuGeometry(
                rsu_id=int(e["id"]),
                carriageway=1 if e["carriageway"] == "forward" else -1,
                pole_x_m=float(e["pole_x_m"]),
                pole_y_m=float(e["pole_y_m"]),
                height_m=float(e["height_m"]),
                zone_offset_m=float(e["zone_offset_m"]),
                zone_length_m=float(e["zone_length_m"]),
                zone_speed_kmh=float(e["zone_speed_kmh"]),
                marker_x_m=float(e.get("marker_x_m", math.nan)),
            )
            scalars: dict[str, Any] = {
                k: (int(e[k]) if k == "frames" else float(e[k])) for k in _SCALARS
            }
            rsus.append(
                RsuSurvey(
                    geometry=geom,
                    served=_parse_profile(e["served"], source, f"{where}.served"),
                    opposite=_parse_profile(e["opposite"], source, f"{where}.opposite"),
                    served_lanes=tuple(
                        _parse_profile(p, source, f"{where}.served_lanes[{j}]")
                        for j, p in enumerate(e.get("served_lanes", []))
                    ),
                    marker_sd_m=float(e.get("marker_sd_m", math.nan)),
                    marker_passes=int(e.get("marker_passes", 0)),
                    speed_mps=float(e.get("speed_mps", SURVEY_SPEED_KMH / 3.6)),
                    **scalars,
                )
            )
    except KeyError as exc:
        raise ScenarioError("missing", file=source, key=str(exc.args[0])) from exc
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"bad value: {exc}", file=source) from exc
    return SiteSurvey(site=site, drives=drives, rsus=tuple(rsus))


def load_survey(path: str | pathlib.Path) -> SiteSurvey:
    """Read a site table written by ``rfbump survey``."""
    p = pathlib.Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except IsADirectoryError as exc:
        raise ScenarioError("is a directory, expected a survey TOML file", file=str(p)) from exc
    except OSError as exc:
        raise ScenarioError(f"cannot read: {exc.strerror}", file=str(p)) from exc
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"not UTF-8 text: {exc.reason}", file=str(p)) from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"not valid TOML: {exc}", file=str(p)) from exc
    return parse_survey(data, source=str(p))
