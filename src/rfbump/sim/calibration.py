"""Per-site calibration of the IVU from a commissioning survey.

The IVU ranges with a log-distance model and brakes with a planned
deceleration. The paper's defaults (free space with the Table II link budget,
:math:`\\mu g` = 7 m/s^2 on a dry road) are wrong at most real sites: a yagi
beside the road, two-ray ground reflection, a wet surface, a fleet of trucks.
:func:`from_survey` turns a survey of the site (:mod:`rfbump.sim.survey`: a
few drives' log, fitted with nothing of the simulator's truth) into the
controller's parameters:

- the path-loss intercept :math:`A` and exponent :math:`n` of the survey's
  far-field fit, and the scatter of the frames about the surveyed profile,
  split into its correlated part (shadowing, with its decorrelation distance)
  and fading, as the survey estimated them;
- the lateral distance of the RSU from the served lanes (surveyed);
- where the surveyed RSSI peaks relative to the pole (a yagi aimed down the
  road peaks 19-35 m *before* its pole): the peak detector's
  ``peak_offset_m``, the lane-to-lane spread of that peak in ``peak_sigma_m``,
  and how late the near-peak cap can fall past the pole, ``peak_late_m``: the
  latest cap of drives simulated on the surveyed profiles with the surveyed
  noise;
- the pass detector's confirmation ``pass_confirm_m``: the shortest of
  ``CONFIRM_CHOICES_M`` that none of those drives fires before the pole, and
  from it where the detector fires on the surveyed profile (``pass_credit_m``);
- the braking: the friction of the surface as surveyed against the weakest
  brakes of the vehicles the IVU is fitted to (its own configuration), and
  their slowest actuator plus the limiter's response as ``limiter_lag_s``.

The IVU is taken to know these figures for the site it approaches (a site
table keyed by RSU id). :func:`ground_truth_calibration` is the former
calibration, which read the simulator's own mean channel, shadowing and
fading: kept only as an oracle to compare a survey against
(``[ivu] calibration = "ground_truth"``).

Sources: log-distance path loss (Rappaport, *Wireless Communications*, 2nd
ed., eq. 4.68); the survey procedure is this project's.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterator
from typing import Any

import numpy as np

from rfbump import paper
from rfbump.radio.channel import mean_rx_power_dbm
from rfbump.radio.fading import fading_db
from rfbump.sim.scenario import Scenario

#: Far-field survey window, distances before the RSU along the road [m].
SURVEY_NEAR_M = 40.0
SURVEY_FAR_M = 500.0
#: Where the peak is searched: this far before the RSU to this far past it [m].
PEAK_SEARCH_BEFORE_M = 120.0
PEAK_SEARCH_AFTER_M = 20.0
#: Planned deceleration as a share of the worst achievable one [-]; the rest
#: is the margin that lets the estimate move closer while braking.
PLAN_SHARE = 0.5
#: The pass detector's credit keeps this margin to the survey's earliest firing [m].
PASS_CREDIT_MARGIN_M = 30.0
#: Calibration modes of the ``[ivu] calibration`` key.
CALIBRATIONS = ("site", "ground_truth", "none")
#: The pass detector's confirmation lengths the survey chooses from [m]: the
#: shortest that never fires before the pole in ``CONFIRM_DRAWS`` shadowing and
#: fading draws on the served lanes' mean profile (the controller's default
#: first; a two-ray site's nulls before the pole need more).
CONFIRM_CHOICES_M = (15.0, 20.0, 30.0, 40.0, 50.0, 60.0)
CONFIRM_DRAWS = 20_000
#: The draws run from this far before the pole (where tracks begin) to 300 m past it [m].
CONFIRM_FROM_M = 500.0
CONFIRM_STEP_M = 2.0


def _lanes(scenario: Scenario, carriageway: int) -> tuple[float, ...]:
    return scenario.lanes_forward_m if carriageway > 0 else scenario.lanes_reverse_m


def _fading_sigma_db(scenario: Scenario) -> float:
    """Spread of the fading gain [dB], from 20,000 draws with a fixed seed."""
    fd = scenario.channel.fading
    if fd.model == "none":
        return 0.0
    rng = np.random.default_rng(0)
    return float(np.std(fading_db(fd, 20_000, rng)))


def _drive_grid() -> np.ndarray:
    """The survey's simulated drives, metres past the pole (negative before)."""
    return np.arange(-CONFIRM_FROM_M, 300.0 + 1e-9, CONFIRM_STEP_M)


def _noisy_drives(
    along_m: np.ndarray,
    rssi_dbm: np.ndarray,
    smoothing_m: float,
    shadow_db: float,
    decorrelation_m: float,
    fade_db: float,
    draws: int,
    seed: int,
) -> Iterator[tuple[float, np.ndarray, np.ndarray]]:
    """The survey's simulated drives, step by step: ``(a, smoothed, lag)`` per sample.

    Each of ``draws`` drives adds to the mean profile ``rssi_dbm`` Gudmundson
    shadowing of ``shadow_db`` correlated over ``decorrelation_m`` and
    independent fading of ``fade_db`` per sample, and smooths it as the
    controller does (exponentially over ``smoothing_m`` of distance); ``lag``
    is that smoother's mean delay [m], which the controller takes off the
    position of a maximum. The first triple, at ``a = -inf``, is the drives'
    starting level, before the first sample.
    """
    rng = np.random.default_rng(seed)
    step = float(along_m[1] - along_m[0])
    rho = math.exp(-step / max(decorrelation_m, 1e-9))
    alpha = -math.expm1(-step / smoothing_m)
    shadow = shadow_db * rng.standard_normal(draws)
    sm = rssi_dbm[0] + shadow
    lag = np.zeros(draws)
    yield -math.inf, sm, lag
    for a, r in zip(along_m, rssi_dbm, strict=True):
        shadow = rho * shadow + shadow_db * math.sqrt(1.0 - rho * rho) * rng.standard_normal(draws)
        sm = sm + alpha * (r + shadow + fade_db * rng.standard_normal(draws) - sm)
        lag = (1.0 - alpha) * (lag + step)
        yield float(a), sm, lag


def pass_fires_m(
    along_m: np.ndarray,
    rssi_dbm: np.ndarray,
    drop_db: float,
    smoothing_m: float,
    confirm_m: float,
    *,
    shadow_db: float = 0.0,
    decorrelation_m: float = 1.0,
    fade_db: float = 0.0,
    draws: int = 1,
    seed: int = 0,
    until_m: float = math.inf,
) -> np.ndarray:
    """Where the IVU's pass detector first fires on each of ``draws`` drives [m past the pole].

    ``along_m`` runs from before the pole (negative) to past it (positive), in
    even steps, up to ``until_m``; the detector is the controller's (exponential
    smoother over distance, ``drop_db`` below the running maximum for
    ``confirm_m``), on the drives of :func:`_noisy_drives` (no noise by
    default). NaN where it never fires.
    """
    mx = np.full(draws, -np.inf)
    cand = np.full(draws, np.nan)
    fired = np.full(draws, np.nan)
    drives = _noisy_drives(
        along_m, rssi_dbm, smoothing_m, shadow_db, decorrelation_m, fade_db, draws, seed
    )
    for a, sm, _ in drives:
        if a >= until_m:
            break
        np.maximum(mx, sm, out=mx)
        if a == -math.inf:
            continue
        low = sm <= mx - drop_db
        cand = np.where(low, np.where(np.isnan(cand), a, cand), np.nan)
        fired = np.where(np.isnan(fired) & low & (a - cand >= confirm_m), a, fired)
    return fired


def peak_caps_m(
    along_m: np.ndarray,
    rssi_dbm: np.ndarray,
    drop_db: float,
    smoothing_m: float,
    peak_offset_m: float,
    window_m: float,
    *,
    shadow_db: float = 0.0,
    decorrelation_m: float = 1.0,
    fade_db: float = 0.0,
    draws: int = 1,
    seed: int = 0,
) -> np.ndarray:
    """Where the IVU's near-peak cap puts the pole on each of ``draws`` drives [m past it].

    The controller's rule on the drives of :func:`_noisy_drives`: the first
    time the smoothed RSSI falls ``drop_db`` below its running maximum (taken
    from ``window_m`` before the pole on: the near window), the pole is put
    at that maximum's position, less the smoother's lag and ``peak_offset_m``.
    Positive values are caps past the real pole. NaN where the RSSI never falls
    that far.
    """
    mx = np.full(draws, -np.inf)
    at = np.full(draws, np.nan)
    cap = np.full(draws, np.nan)
    drives = _noisy_drives(
        along_m, rssi_dbm, smoothing_m, shadow_db, decorrelation_m, fade_db, draws, seed
    )
    for a, sm, lag in drives:
        if a < -window_m:
            continue
        live = np.isnan(cap)
        up = live & (sm > mx)
        mx = np.where(up, sm, mx)
        at = np.where(up, a - lag, at)
        cap = np.where(live & (sm <= mx - drop_db), at - peak_offset_m, cap)
    return cap


def pass_fires_past_pole_m(
    along_m: np.ndarray, rssi_dbm: np.ndarray, drop_db: float, smoothing_m: float, confirm_m: float
) -> float:
    """Where the pass detector fires on a median RSSI profile [m past the pole]
    (:func:`pass_fires_m` with no noise); NaN if it never fires."""
    return float(pass_fires_m(along_m, rssi_dbm, drop_db, smoothing_m, confirm_m)[0])


def early_pass_draws(
    along_m: np.ndarray,
    rssi_dbm: np.ndarray,
    drop_db: float,
    smoothing_m: float,
    confirm_m: float,
    shadow_db: float,
    decorrelation_m: float,
    fade_db: float,
    draws: int,
    seed: int = 0,
) -> int:
    """How many of ``draws`` noisy drives (see :func:`pass_fires_m`) fire the
    pass detector before the pole."""
    fired = pass_fires_m(
        along_m,
        rssi_dbm,
        drop_db,
        smoothing_m,
        confirm_m,
        shadow_db=shadow_db,
        decorrelation_m=decorrelation_m,
        fade_db=fade_db,
        draws=draws,
        seed=seed,
        until_m=0.0,
    )
    return int(np.isfinite(fired).sum())


@functools.lru_cache(maxsize=64)
def _surveyed_confirm(
    profiles: tuple[bytes, ...],
    drop_db: float,
    smoothing_m: float,
    shadow_db: float,
    decorrelation_m: float,
    fade_db: float,
) -> float:
    """The shortest of ``CONFIRM_CHOICES_M`` no drive fires before the pole.

    ``profiles``: each served lane's mean RSSI on the survey's drive grid, as
    the bytes of a float64 array (hashable: the same site is surveyed once per
    process; about 0.2 s a lane).
    """
    drive = _drive_grid()
    arrays = [np.frombuffer(b, dtype=np.float64) for b in profiles]
    for confirm in CONFIRM_CHOICES_M:
        early = sum(
            early_pass_draws(
                drive,
                prof,
                drop_db,
                smoothing_m,
                confirm,
                shadow_db,
                decorrelation_m,
                fade_db,
                CONFIRM_DRAWS,
                seed=k,
            )
            for k, prof in enumerate(arrays)
        )
        if early == 0:
            return confirm
    return CONFIRM_CHOICES_M[-1]


@functools.lru_cache(maxsize=64)
def _surveyed_late_cap(
    profiles: tuple[bytes, ...],
    drop_db: float,
    smoothing_m: float,
    peak_offset_m: float,
    window_m: float,
    shadow_db: float,
    decorrelation_m: float,
    fade_db: float,
) -> float:
    """The latest near-peak cap of ``CONFIRM_DRAWS`` drives per lane [m past the pole].

    The drives are those of :func:`_surveyed_confirm` (the same seeds);
    ``profiles`` as there. ``-inf`` if no drive's RSSI falls far enough.
    """
    drive = _drive_grid()
    latest = -math.inf
    for k, b in enumerate(profiles):
        caps = peak_caps_m(
            drive,
            np.frombuffer(b, dtype=np.float64),
            drop_db,
            smoothing_m,
            peak_offset_m,
            window_m,
            shadow_db=shadow_db,
            decorrelation_m=decorrelation_m,
            fade_db=fade_db,
            draws=CONFIRM_DRAWS,
            seed=k,
        )
        if np.isfinite(caps).any():
            latest = max(latest, float(np.nanmax(caps)))
    return latest


def ground_truth_calibration(scenario: Scenario) -> dict[str, Any]:
    """The oracle calibration: what a perfect survey would give, read from the simulator.

    For comparison only (``calibration = "ground_truth"``): it reads the
    scenario's mean channel, its shadowing and fading parameters and the exact
    lane offsets, which no commissioning engineer has.

    Returns
    -------
    dict
        Keyword arguments for :class:`rfbump.ivu.controller.IvuParams`:
        ``pathloss`` and ``fit`` as nested dicts (fields of
        :class:`~rfbump.ivu.ranging.PathLossModel` and
        :class:`~rfbump.ivu.ranging.FitParams`), ``max_decel_mps2``,
        ``plan_decel_mps2``, ``limiter_lag_s``. Empty entries are left out
        (a scenario with no RSU gets only the braking figures).
    """
    ch = scenario.channel
    dists: list[np.ndarray] = []
    rssis: list[np.ndarray] = []
    laterals: list[float] = []
    peaks: list[float] = []
    fires: list[float] = []
    from rfbump.ivu.controller import IvuParams

    defaults = IvuParams()
    # The pass detector surveyed is the one the IVU will run: the scenario's
    # ``[ivu]`` settings of it, else the controller's defaults.
    detector = {
        key: float(scenario.ivu.get(key, getattr(defaults, key)))
        for key in (
            "pass_drop_db",
            "pass_smoothing_m",
            "pass_confirm_m",
            "near_drop_db",
            "near_window_m",
        )
    }
    past = np.arange(-300.0, 300.0 + 1e-9, 1.0)
    drive = _drive_grid()
    lane_profiles: list[np.ndarray] = []
    drive_profiles: list[np.ndarray] = []
    along = np.arange(SURVEY_NEAR_M, SURVEY_FAR_M + 1e-9, 2.0)
    fine = np.arange(-PEAK_SEARCH_AFTER_M, PEAK_SEARCH_BEFORE_M + 1e-9, 0.5)
    for r in scenario.rsus:
        if not r.enabled:
            continue
        for y in _lanes(scenario, r.carriageway):
            h = math.hypot(y - r.tx.y_m, ch.rx_height_m - r.tx.height_m)
            laterals.append(h)
            x = r.tx.x_m - r.carriageway * along
            m = mean_rx_power_dbm(ch, r.tx, x, np.full(x.size, y))
            dists.append(np.hypot(along, h))
            rssis.append(np.asarray(m))
            xf = r.tx.x_m - r.carriageway * fine
            mf = np.asarray(mean_rx_power_dbm(ch, r.tx, xf, np.full(xf.size, y)))
            peaks.append(float(fine[int(np.argmax(mf))]))
            xp = r.tx.x_m + r.carriageway * past
            lane_profiles.append(np.asarray(mean_rx_power_dbm(ch, r.tx, xp, np.full(xp.size, y))))
            xd = r.tx.x_m + r.carriageway * drive
            drive_profiles.append(np.asarray(mean_rx_power_dbm(ch, r.tx, xd, np.full(xd.size, y))))
    out: dict[str, Any] = {}
    fade_db = _fading_sigma_db(scenario)
    # The served lanes' mean profiles on the drive grid, hashable for the
    # surveys' caches.
    surveyed = tuple(prof.astype(np.float64).tobytes() for prof in drive_profiles)
    if drive_profiles and "pass_confirm_m" not in scenario.ivu:
        # The pass detector's confirmation, long enough that no drive's RSSI
        # fires it before the pole (session 8's traces on the wet road: a null
        # of the ground reflection 60-70 m before the pole, 17 dB under the
        # plateau before it, fired it with a shadowing dip; the hold counted
        # from that "pass" ended 40 m short of the zone).
        confirm = _surveyed_confirm(
            surveyed,
            detector["pass_drop_db"],
            detector["pass_smoothing_m"],
            ch.shadowing_db,
            ch.decorrelation_m,
            fade_db,
        )
        detector["pass_confirm_m"] = confirm
        if confirm != defaults.pass_confirm_m:
            out["pass_confirm_m"] = confirm
    for mp in lane_profiles:
        fires.append(
            pass_fires_past_pole_m(
                past,
                mp,
                detector["pass_drop_db"],
                detector["pass_smoothing_m"],
                detector["pass_confirm_m"],
            )
        )
    if dists:
        from rfbump.ivu.ranging import calibrate

        lateral = float(np.mean(laterals))
        fitted = calibrate(np.concatenate(dists), np.concatenate(rssis), lateral_offset_m=lateral)
        resid_db = fitted.sigma_db
        shadow_db = ch.shadowing_db
        total = math.sqrt(resid_db**2 + shadow_db**2 + fade_db**2)
        sigma = min(max(total, 1.0), 30.0)
        shadow_fraction = (shadow_db**2 + resid_db**2) / max(total**2, 1e-9)
        out["pathloss"] = {
            "rssi_1m_dbm": fitted.rssi_1m_dbm,
            "exponent": fitted.exponent,
            "sigma_db": sigma,
            "lateral_offset_m": min(max(lateral, 0.1), 100.0),
            "shadow_fraction": min(max(shadow_fraction, 0.0), 1.0),
            "decorrelation_m": min(max(ch.decorrelation_m, 0.1), 10000.0),
        }
        peak_before = float(np.mean(peaks))
        spread = float(np.max(peaks) - np.min(peaks)) / 2.0
        if fires and all(math.isfinite(f) for f in fires):
            out["pass_credit_m"] = max(min(fires) - PASS_CREDIT_MARGIN_M, 0.0)
        out["fit"] = {
            "peak_offset_m": -peak_before,
            "peak_sigma_m": math.hypot(8.0, spread),
        }
        # How late the near-peak cap can fall: the latest cap of the survey's
        # drives, where the zone's near bound must still reach (session 9's
        # traces of the million sweep: 19 of its 24 crossings over 12 km/h,
        # on the highway and two_rsus, had their cap 29-45 m past the pole,
        # from a shadowing maximum on the yagi's flat peak; the near bound,
        # two sigmas of the lanes' spread, stood 16-23 m before it).
        late = _surveyed_late_cap(
            surveyed,
            detector["near_drop_db"],
            detector["pass_smoothing_m"],
            -peak_before,
            detector["near_window_m"],
            shadow_db,
            ch.decorrelation_m,
            fade_db,
        )
        if late > 0.0:
            out["fit"]["peak_late_m"] = min(late, 1000.0)
    out.update(_braking(scenario, scenario.friction))
    return out


def _braking(scenario: Scenario, friction: float) -> dict[str, Any]:
    """Planned and hardest braking, and the lag, of the vehicles the IVU is fitted to."""
    out: dict[str, Any] = {}
    # Braking: the weakest brakes of the classes the IVU limits, on this surface.
    limited = set()
    for flow in (scenario.forward, scenario.reverse):
        if flow.share > 0:
            limited |= {c for c, share in flow.mix if share > 0}
    classes = [scenario.classes[c] for c in sorted(limited) if not scenario.classes[c].exempt]
    brakes = min((c.max_decel_mps2 for c in classes), default=paper.MU * paper.G_MPS2)
    lag = max((c.actuator_lag_s for c in classes), default=0.0)
    max_decel = min(friction * paper.G_MPS2, brakes)
    out["max_decel_mps2"] = max_decel
    out["plan_decel_mps2"] = PLAN_SHARE * max_decel
    out["limiter_lag_s"] = lag + scenario.limiter_tau_s
    return out


def _lane_drive_profiles(rs: Any) -> tuple[np.ndarray, ...]:
    """The served lanes' surveyed profiles on the drive grid (gaps from the fit)."""
    drive = _drive_grid()
    h = math.hypot(rs.lateral_m, rs.geometry.height_m - 1.5)
    model = rs.rssi_1m_dbm - 10.0 * rs.exponent * np.log10(np.hypot(drive, h))
    out = []
    for prof in rs.served_lanes or (rs.served,):
        vals = prof.at(drive)
        ok = np.isfinite(vals)
        if ok.sum() < 2:
            out.append(model)
            continue
        first, last = np.flatnonzero(ok)[[0, -1]]
        filled = vals.copy()
        filled[:first] = model[:first] + (vals[first] - model[first])
        filled[last + 1 :] = vals[last]
        inner = ~np.isfinite(filled)
        if inner.any():
            filled[inner] = np.interp(drive[inner], drive[~inner], filled[~inner])
        out.append(filled)
    return tuple(out)


def from_survey(scenario: Scenario, survey: Any) -> dict[str, Any]:
    """The controller's parameters for ``scenario``'s vehicles from a site survey.

    ``survey`` is a :class:`rfbump.sim.survey.SiteSurvey`; of ``scenario``
    only the ``[ivu]`` settings of the pass detector and the vehicle classes
    the IVU is fitted to (their brakes, their actuator lag) are read, and the
    surface's friction as surveyed is taken from the survey's scenario (the
    caller passes the surveyed state, not today's).

    Returns keyword arguments for :class:`rfbump.ivu.controller.IvuParams`
    (``pathloss`` and ``fit`` as nested dicts).
    """
    from rfbump.ivu.controller import IvuParams

    defaults = IvuParams()
    detector = {
        key: float(scenario.ivu.get(key, getattr(defaults, key)))
        for key in (
            "pass_drop_db",
            "pass_smoothing_m",
            "pass_confirm_m",
            "near_drop_db",
            "near_window_m",
        )
    }
    out: dict[str, Any] = {}
    rsus = [r for r in survey.rsus if r.frames > 0]
    if rsus:
        profiles = [p for r in rsus for p in _lane_drive_profiles(r)]
        surveyed = tuple(p.astype(np.float64).tobytes() for p in profiles)
        shadow = float(np.mean([r.shadow_db for r in rsus]))
        fade = float(np.mean([r.fade_db for r in rsus]))
        dc = float(np.median([r.decorrelation_m for r in rsus]))
        if "pass_confirm_m" not in scenario.ivu:
            confirm = _surveyed_confirm(
                surveyed,
                detector["pass_drop_db"],
                detector["pass_smoothing_m"],
                shadow,
                dc,
                fade,
            )
            detector["pass_confirm_m"] = confirm
            if confirm != defaults.pass_confirm_m:
                out["pass_confirm_m"] = confirm
        past = np.arange(-300.0, 300.0 + 1e-9, 1.0)
        drive = _drive_grid()
        fires = [
            pass_fires_past_pole_m(
                past,
                np.interp(past, drive, p),
                detector["pass_drop_db"],
                detector["pass_smoothing_m"],
                detector["pass_confirm_m"],
            )
            for p in profiles
        ]
        a = float(np.mean([r.rssi_1m_dbm for r in rsus]))
        n = float(np.mean([r.exponent for r in rsus]))
        lateral = float(np.mean([r.lateral_m for r in rsus]))
        fit_sd = float(np.sqrt(np.mean([r.fit_sigma_db**2 for r in rsus])))
        sigma = min(max(fit_sd, 1.0), 30.0)
        out["pathloss"] = {
            "rssi_1m_dbm": a,
            "exponent": min(max(n, 1.0), 6.0),
            "sigma_db": sigma,
            "lateral_offset_m": min(max(lateral, 0.1), 100.0),
            # All but the white part (fading) is correlated along the road.
            "shadow_fraction": min(max(1.0 - fade**2 / max(sigma**2, 1e-9), 0.0), 1.0),
            "decorrelation_m": min(max(dc, 0.1), 10000.0),
        }
        fine = np.arange(-PEAK_SEARCH_BEFORE_M, PEAK_SEARCH_AFTER_M + 1e-9, 0.5)
        peaks = [float(fine[int(np.argmax(np.interp(fine, drive, p)))]) for p in profiles]
        peak_u = float(np.mean(peaks))
        spread = float(np.max(peaks) - np.min(peaks)) / 2.0
        if fires and all(math.isfinite(f) for f in fires):
            out["pass_credit_m"] = max(min(fires) - PASS_CREDIT_MARGIN_M, 0.0)
        out["fit"] = {"peak_offset_m": peak_u, "peak_sigma_m": math.hypot(8.0, spread)}
        late = _surveyed_late_cap(
            surveyed,
            detector["near_drop_db"],
            detector["pass_smoothing_m"],
            peak_u,
            detector["near_window_m"],
            shadow,
            dc,
            fade,
        )
        if late > 0.0:
            out["fit"]["peak_late_m"] = min(late, 1000.0)
    out.update(_braking(scenario, scenario.friction))
    return out
