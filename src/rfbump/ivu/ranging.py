"""Ranging and direction: how far the RSU is, and whether the vehicle approaches it.

Kept as one file (over 800 lines): the three estimators share one path-loss model and
the paper's filter, and are compared side by side (:mod:`rfbump.ivu.replay`).

Three estimators share one path-loss model (:class:`PathLossModel`); the
first two are the paper's and stay as references (the controller,
:mod:`rfbump.ivu.controller`, ranges with its own belief), the third is this
project's. ``rfbump replay`` runs all three on measured logs
(:mod:`rfbump.ivu.replay`).

``threshold`` (the paper's reference estimator, :func:`threshold_distance_m`)
    The RSU is taken to be at the reference distance
    :math:`d_{ref} = 10^{(A - r_{ref})/(10 n)}` whenever the eq. (6) filtered
    RSSI :math:`\\bar r` is at or above the reference level
    :math:`r_{ref} = -48` dBm (:data:`rfbump.paper.REFERENCE_RSSI_DBM`); below
    it there is no distance. Direction: the sign of the FIR's trend
    (:func:`rfbump.ivu.filters.trend_direction`). The paper sets the level
    8 dB under the -40.03 dBm average it simulated at the RSU
    (:data:`rfbump.paper.RSU_AVG_RSSI_DBM`). Its text states the trigger the
    other way round (an RSSI at or below the level), which, read literally,
    holds from first reception 400 m out; the level is read here, as in
    :mod:`rfbump.report.claims`, as reached from below.
``inversion`` (:func:`inversion_distance_m`)
    Invert the log-distance model sample by sample on the filtered RSSI,
    :math:`\\hat d = 10^{(A - \\bar r)/(10 n)}`. Direction: FIR trend.
``fit`` (this project's, :class:`RangeBank`)
    All samples of an approach constrain one static unknown, the RSU's
    position :math:`D` along the vehicle's odometer axis :math:`s`. Each raw
    RSSI sample obeys

    .. math::

        r_k = A + b_k - 5 n \\log_{10}\\big((D - s_k)^2 + h^2\\big) + e_k,
        \\qquad e_k \\sim \\mathcal N(0, \\sigma_f^2)

    with the intercept :math:`A` [dBm at 1 m] (unknown per vehicle, prior from
    calibration), the exponent :math:`n` (calibrated), the RSU's lateral
    offset :math:`h` [m] and the shadowing :math:`b_k` [dB], correlated along
    the road. An extended Kalman filter over :math:`(\\ln|D - s_0|, A, b)` fits
    it in O(1) per sample per vehicle (a 3x3 covariance, no sample history).
    Two such filters run side by side, one for "the RSU was ahead when first
    heard" (:math:`D > s_0`) and one for "behind" (:math:`D < s_0`); the
    running log-likelihood ratio of their innovations decides the direction
    (a sequential likelihood-ratio test on the same model). The RSSI peak as
    the vehicle passes the RSU is fused as a direct position fix
    :math:`D \\approx s_{peak}` once the distance-smoothed RSSI has fallen
    ``peak_drop_db`` below its maximum.

All per-vehicle state lives in :class:`RangeBank`, structure of arrays, one row
per vehicle; every update takes a boolean mask of the rows to advance, and one
compiled loop (:func:`rfbump.jit.jit`) advances them.

Sources: Agbolade, "Radio Frequency Speed Bumps ...", eq. (6), the operation
protocol (Fig. 4) and the -48 dBm reference (Fig. 5); log-distance path loss
(Rappaport, *Wireless Communications*, 2nd ed., eq. 4.68); Gudmundson,
"Correlation model for shadow fading in mobile radio systems", Electronics
Letters 27(23), 1991; EKF (Bar-Shalom et al., *Estimation with Applications to
Tracking and Navigation*, ch. 10); SPRT (Wald, 1945).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from rfbump import paper
from rfbump.errors import ParameterError
from rfbump.jit import jit, jit_inline

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

LN10 = math.log(10.0)

#: The peak detector's bounded history: slots, and odometer step between them [m].
RING_SLOTS = 16
RING_STEP_M = 5.0

#: Names of the estimators, in the order ``rfbump replay --list-estimators`` prints them.
ESTIMATOR_NAMES: tuple[str, ...] = ("threshold", "inversion", "fit")


def _finite_in(name: str, value: float, lo: float, hi: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and lo <= value <= hi):
        raise ParameterError(name, value, f"a finite number in [{lo}, {hi}]")


@dataclass(frozen=True)
class PathLossModel:
    """Log-distance RSSI model :math:`r = A - 10 n \\log_{10} d`.

    Parameters
    ----------
    rssi_1m_dbm
        Intercept :math:`A`, the RSSI at 1 m [dBm].
    exponent
        Path-loss exponent :math:`n` [-] (2 in free space).
    sigma_db
        Scatter of one raw RSSI sample about the model (shadowing + fading) [dB].
    intercept_sigma_db
        Prior uncertainty of :math:`A` for an unknown vehicle [dB] (antenna,
        mounting and cable differ per vehicle; an IVU that has calibrated
        itself on earlier passes knows it better).
    lateral_offset_m
        Distance of the RSU from the vehicle's path at the closest point [m];
        the model uses :math:`d = \\sqrt{x^2 + h^2}` for along-road offset x.
    shadow_fraction
        Share of ``sigma_db**2`` that is shadowing, correlated along the road
        (the rest is fast fading, independent from sample to sample) [-].
    decorrelation_m
        Shadowing decorrelation distance :math:`L_c` (Gudmundson's
        exponential model, :math:`\\rho = e^{-\\Delta s / L_c}`) [m].
    """

    rssi_1m_dbm: float = -15.0
    exponent: float = 2.0
    sigma_db: float = 6.0
    intercept_sigma_db: float = 3.0
    lateral_offset_m: float = 5.0
    shadow_fraction: float = 0.5
    decorrelation_m: float = 20.0

    def __post_init__(self) -> None:
        _finite_in("rssi_1m_dbm", self.rssi_1m_dbm, -150.0, 50.0)
        _finite_in("exponent", self.exponent, 1.0, 6.0)
        _finite_in("sigma_db", self.sigma_db, 0.1, 30.0)
        _finite_in("intercept_sigma_db", self.intercept_sigma_db, 0.0, 40.0)
        _finite_in("lateral_offset_m", self.lateral_offset_m, 0.1, 100.0)
        _finite_in("shadow_fraction", self.shadow_fraction, 0.0, 1.0)
        _finite_in("decorrelation_m", self.decorrelation_m, 0.1, 10000.0)

    @property
    def shadow_sigma_db(self) -> float:
        """Standard deviation of the correlated (shadowing) part [dB]."""
        return float(self.sigma_db * math.sqrt(self.shadow_fraction))

    @property
    def fading_sigma_db(self) -> float:
        """Standard deviation of the independent (fast-fading) part [dB], at least 0.5 dB."""
        return float(max(self.sigma_db * math.sqrt(1.0 - self.shadow_fraction), 0.5))

    def rssi_dbm(self, distance_m: FloatArray | float) -> FloatArray:
        """Mean RSSI at a straight-line distance [m] -> [dBm] (any shape)."""
        d = np.maximum(np.asarray(distance_m, dtype=np.float64), 0.1)
        return np.asarray(self.rssi_1m_dbm - 10.0 * self.exponent * np.log10(d))

    def distance_m(self, rssi_dbm: FloatArray | float) -> FloatArray:
        """Invert the model: straight-line distance [m] at an RSSI [dBm] (any shape).

        .. math:: \\hat d = 10^{(A - r)/(10 n)}
        """
        r = np.asarray(rssi_dbm, dtype=np.float64)
        return np.asarray(10.0 ** ((self.rssi_1m_dbm - r) / (10.0 * self.exponent)))

    def along_road_m(self, distance_m: FloatArray | float) -> FloatArray:
        """Along-road offset :math:`x = \\sqrt{\\max(d^2 - h^2, 0)}` [m]."""
        d = np.asarray(distance_m, dtype=np.float64)
        return np.asarray(np.sqrt(np.maximum(d * d - self.lateral_offset_m**2, 0.0)))


def calibrate(
    distance_m: npt.ArrayLike,
    rssi_dbm: npt.ArrayLike,
    *,
    lateral_offset_m: float = 5.0,
    intercept_sigma_db: float | None = None,
) -> PathLossModel:
    """Fit :math:`A` and :math:`n` by least squares on measured pairs.

    Parameters
    ----------
    distance_m, rssi_dbm
        Straight-line distances [m] and RSSI [dBm], same shape ``(k,)``, k >= 3.
    lateral_offset_m
        Carried into the model unchanged [m].
    intercept_sigma_db
        Prior spread of :math:`A`; default: the residual scatter.

    Returns
    -------
    PathLossModel
        With ``sigma_db`` set to the residual standard deviation.
    """
    d = np.asarray(distance_m, dtype=np.float64).ravel()
    r = np.asarray(rssi_dbm, dtype=np.float64).ravel()
    if d.shape != r.shape:
        raise ParameterError("rssi_dbm", r.shape, f"the shape of distance_m {d.shape}")
    ok = np.isfinite(d) & np.isfinite(r) & (d > 0)
    if int(ok.sum()) < 3:
        raise ParameterError("distance_m", int(ok.sum()), "at least 3 finite positive samples")
    x = -10.0 * np.log10(np.maximum(d[ok], 1.0))
    design = np.column_stack([np.ones_like(x), x])
    coef, *_ = np.linalg.lstsq(design, r[ok], rcond=None)
    resid = r[ok] - design @ coef
    sigma = float(np.std(resid, ddof=2)) if resid.size > 2 else 6.0
    exponent = float(np.clip(coef[1], 1.0, 6.0))
    return PathLossModel(
        rssi_1m_dbm=float(coef[0]),
        exponent=exponent,
        sigma_db=max(sigma, 0.1),
        intercept_sigma_db=sigma if intercept_sigma_db is None else intercept_sigma_db,
        lateral_offset_m=lateral_offset_m,
    )


def threshold_distance_m(
    filtered_dbm: npt.ArrayLike,
    model: PathLossModel,
    reference_rssi_dbm: float = paper.REFERENCE_RSSI_DBM,
) -> FloatArray:
    """The paper's reference estimator: the RSU is :math:`d_{ref}` away once the level is reached.

    .. math::

        \\hat d[k] =
        \\begin{cases}
            d_{ref} = 10^{(A - r_{ref})/(10 n)} & \\bar r[k] \\ge r_{ref} \\\\
            \\text{none (NaN)} & \\text{otherwise}
        \\end{cases}

    Parameters
    ----------
    filtered_dbm
        The eq. (6) filtered RSSI :math:`\\bar r`, any shape [dBm]
        (:func:`rfbump.ivu.filters.moving_average` of the raw samples).
    model
        Gives :math:`d_{ref}`, the straight-line distance at which the model
        puts the reference level (the paper's free-space budget puts -48 dBm
        about 20 m from the RSU; :func:`calibrate` a measured one).
    reference_rssi_dbm
        :math:`r_{ref}` [dBm]; the paper's -48 dBm by default.

    Returns
    -------
    numpy.ndarray
        Shape of ``filtered_dbm``: :math:`d_{ref}` [m] where the filtered RSSI
        is at or above the level, NaN elsewhere (and where it is NaN).

    Source: Agbolade, the operation protocol (Fig. 4) and the reference level
    (Fig. 5).
    """
    if not (isinstance(reference_rssi_dbm, int | float) and math.isfinite(reference_rssi_dbm)):
        raise ParameterError("reference_rssi_dbm", reference_rssi_dbm, "a finite number [dBm]")
    r = np.asarray(filtered_dbm, dtype=np.float64)
    d_ref = float(model.distance_m(reference_rssi_dbm))
    return np.asarray(np.where(r >= reference_rssi_dbm, d_ref, np.nan))


def inversion_distance_m(filtered_dbm: npt.ArrayLike, model: PathLossModel) -> FloatArray:
    """Invert the log-distance model on every filtered sample.

    .. math:: \\hat d[k] = 10^{(A - \\bar r[k])/(10 n)}

    Parameters
    ----------
    filtered_dbm
        The eq. (6) filtered RSSI, any shape [dBm].
    model
        The path-loss model to invert.

    Returns
    -------
    numpy.ndarray
        Straight-line distance [m], shape of ``filtered_dbm`` (NaN where it is NaN).
    """
    return model.distance_m(np.asarray(filtered_dbm, dtype=np.float64))


@dataclass(frozen=True)
class FitParams:
    """Tuning of the ``fit`` estimator.

    Parameters
    ----------
    gate_sigma
        Innovations are clipped at this many standard deviations (robustness
        to deep fades) [-].
    intercept_drift_db
        Random-walk standard deviation of :math:`A` per sample [dB].
    llr_cap
        The direction log-likelihood ratio is clipped to +-this [-].
    peak_drop_db
        The distance-smoothed RSSI must fall this far below its maximum for
        the peak to count as a position fix [dB].
    peak_min_travel_m
        ... and the vehicle must have travelled this far past it [m].
    peak_sigma_m
        Standard deviation of the peak position fix [m].
    peak_gate_m
        The fix is used only if the filter put the RSU within this distance of
        the peak position [m] (rejects a fading maximum far from the RSU).
    peak_offset_m
        Where the RSSI peak lies relative to the RSU along the direction of
        travel [m] (0 for an omnidirectional pattern; a narrow beam aimed at
        the traffic peaks before the RSU, i.e. negative; calibrated).
    peak_smoothing_m
        Length of the exponential smoother over distance that the peak
        detector watches [m].
    peak_alpha_max
        ... and its largest gain per sample, so that it also averages at
        least about ``1/peak_alpha_max`` samples of fast fading at speed [-].
    position_floor_m
        Standard deviation for model error added to the filter's in the
        position bounds the controller brakes and releases on [m].
    near_freeze_m
        Within this distance of the estimated RSU the position is not updated
        from RSSI (the peak fix takes over) [m]; 0 disables.
    peak_confirm_m
        ... and stay that far below it (not climbing back within half the
        drop) for this much further travel [m]: a shadowing dip recovers, a
        pass keeps falling.
    peak_rise_db
        The smoothed RSSI must also have risen this much into the peak over the
        ``peak_min_travel_m`` before it [dB].
    peak_level_m
        The peak must be at least as strong as the model's RSSI at this
        distance (rejects shadowing maxima far from the RSU) [m].
    peak_chi2_gate
        Also require the peak to agree with the filter within ``gate_sigma``
        standard deviations (off by default: the filter is least reliable
        exactly where the peak is).
    peak_late_m
        How far past the pole the controller's near-peak cap can fall: the
        zone's near bound is put at least this far before the cap (else
        ``k_sigma`` peak sigmas before it) [m]; set from a survey of the site
        (the legacy controller's cap search is gone). 0: the sigmas alone.
    """

    gate_sigma: float = 2.5
    intercept_drift_db: float = 0.05
    llr_cap: float = 40.0
    peak_drop_db: float = 10.0
    peak_min_travel_m: float = 15.0
    peak_sigma_m: float = 8.0
    peak_gate_m: float = 60.0
    peak_offset_m: float = 0.0
    peak_smoothing_m: float = 5.0
    peak_alpha_max: float = 0.25
    position_floor_m: float = 10.0
    near_freeze_m: float = 30.0
    peak_confirm_m: float = 10.0
    peak_rise_db: float = 6.0
    peak_level_m: float = 30.0
    peak_chi2_gate: bool = False
    peak_late_m: float = 0.0

    def __post_init__(self) -> None:
        _finite_in("gate_sigma", self.gate_sigma, 0.5, 100.0)
        _finite_in("intercept_drift_db", self.intercept_drift_db, 0.0, 10.0)
        _finite_in("llr_cap", self.llr_cap, 1.0, 1e6)
        _finite_in("peak_drop_db", self.peak_drop_db, 0.0, 60.0)
        _finite_in("peak_min_travel_m", self.peak_min_travel_m, 0.0, 1000.0)
        _finite_in("peak_sigma_m", self.peak_sigma_m, 0.1, 1000.0)
        _finite_in("peak_gate_m", self.peak_gate_m, 0.0, 10000.0)
        _finite_in("peak_offset_m", self.peak_offset_m, -1000.0, 1000.0)
        _finite_in("peak_smoothing_m", self.peak_smoothing_m, 0.1, 1000.0)
        _finite_in("peak_alpha_max", self.peak_alpha_max, 0.01, 1.0)
        _finite_in("position_floor_m", self.position_floor_m, 0.0, 1000.0)
        _finite_in("near_freeze_m", self.near_freeze_m, 0.0, 1000.0)
        _finite_in("peak_confirm_m", self.peak_confirm_m, 0.0, 1000.0)
        _finite_in("peak_rise_db", self.peak_rise_db, 0.0, 60.0)
        _finite_in("peak_level_m", self.peak_level_m, 1.0, 10000.0)
        _finite_in("peak_late_m", self.peak_late_m, 0.0, 1000.0)


# --- the fit estimator's compiled loop ------------------------------------------------
# The model and the tuning reach the loop packed into one float64 vector
# (:func:`_pack`), index names ``_P_*``.
(
    _P_A,  # intercept A [dBm at 1 m]
    _P_N,  # path-loss exponent n [-]
    _P_A_SIGMA,  # prior standard deviation of A [dB]
    _P_H,  # lateral offset h [m]
    _P_SHADOW_SIGMA,  # shadowing standard deviation sigma_b [dB]
    _P_FADE_SIGMA,  # fast-fading standard deviation sigma_f [dB]
    _P_DECORR,  # shadowing decorrelation distance L_c [m]
    _P_GATE,
    _P_DRIFT,
    _P_LLR_CAP,
    _P_PEAK_DROP,
    _P_PEAK_TRAVEL,
    _P_PEAK_SIGMA,
    _P_PEAK_GATE,
    _P_PEAK_OFFSET,
    _P_PEAK_SMOOTH,
    _P_PEAK_ALPHA,
    _P_NEAR_FREEZE,
    _P_PEAK_CONFIRM,
    _P_PEAK_RISE,
    _P_PEAK_LEVEL,
    _P_CHI2,
    _P_SIZE,
) = range(23)


def _pack(model: PathLossModel, fit: FitParams) -> FloatArray:
    """The parameter vector the compiled loop reads (indices ``_P_*``)."""
    P = np.zeros(_P_SIZE)
    P[_P_A] = model.rssi_1m_dbm
    P[_P_N] = model.exponent
    P[_P_A_SIGMA] = model.intercept_sigma_db
    P[_P_H] = model.lateral_offset_m
    P[_P_SHADOW_SIGMA] = model.shadow_sigma_db
    P[_P_FADE_SIGMA] = model.fading_sigma_db
    P[_P_DECORR] = model.decorrelation_m
    P[_P_GATE] = fit.gate_sigma
    P[_P_DRIFT] = fit.intercept_drift_db
    P[_P_LLR_CAP] = fit.llr_cap
    P[_P_PEAK_DROP] = fit.peak_drop_db
    P[_P_PEAK_TRAVEL] = fit.peak_min_travel_m
    P[_P_PEAK_SIGMA] = fit.peak_sigma_m
    P[_P_PEAK_GATE] = fit.peak_gate_m
    P[_P_PEAK_OFFSET] = fit.peak_offset_m
    P[_P_PEAK_SMOOTH] = fit.peak_smoothing_m
    P[_P_PEAK_ALPHA] = fit.peak_alpha_max
    P[_P_NEAR_FREEZE] = fit.near_freeze_m
    P[_P_PEAK_CONFIRM] = fit.peak_confirm_m
    P[_P_PEAK_RISE] = fit.peak_rise_db
    P[_P_PEAK_LEVEL] = fit.peak_level_m
    P[_P_CHI2] = 1.0 if fit.peak_chi2_gate else 0.0
    return P


@jit_inline
def _mn(a: float, b: float) -> float:
    """``numpy.minimum``: NaN if either is NaN."""
    if a != a or b != b:
        return math.nan
    return a if a < b else b


@jit_inline
def _mx(a: float, b: float) -> float:
    """``numpy.maximum``: NaN if either is NaN."""
    if a != a or b != b:
        return math.nan
    return a if a > b else b


@jit_inline
def _clip(x: float, lo: float, hi: float) -> float:
    """``numpy.clip``."""
    return _mn(_mx(x, lo), hi)


@jit
def _reset_rows(
    mask: Any,
    samples: Any,
    llr: Any,
    peak_rssi: Any,
    peak_fixed: Any,
    cand_s: Any,
    peak_rise: Any,
    ring_s: Any,
    ring_last: Any,
) -> None:
    """Forget the track of every row where ``mask`` is true (the next sample starts anew)."""
    for i in range(mask.shape[0]):
        if mask[i]:
            samples[i] = 0
            llr[i] = 0.0
            peak_rssi[i] = -math.inf
            peak_fixed[i] = False
            cand_s[i] = math.nan
            peak_rise[i] = 0.0
            for k in range(ring_s.shape[0]):
                ring_s[k, i] = math.inf
            ring_last[i] = -math.inf


@jit_inline
def _update(
    i: int,
    s: float,
    r: float,
    x: Any,
    pc: Any,
    s0: Any,
    last_s: Any,
    llr: Any,
    samples: Any,
    peak_rssi: Any,
    peak_s: Any,
    peak_fixed: Any,
    smooth: Any,
    cand_s: Any,
    peak_rise: Any,
    smooth_lag: Any,
    ring_s: Any,
    ring_dbm: Any,
    ring_head: Any,
    ring_last: Any,
    P: Any,
) -> None:
    """Advance row ``i`` by one raw RSSI sample ``r`` [dBm] at odometer ``s`` [m].

    The first sample initializes both hypotheses from the model's inversion;
    later ones go through :func:`_ekf`; every one feeds the peak detector
    (:func:`_peak`). Equations in :class:`RangeBank`'s docstring.
    """
    n_exp = P[_P_N]
    c = LN10 / (10.0 * n_exp)  # d theta / dr = -c  (theta = ln d, r = A - 10 n log10 d)
    f_var = P[_P_FADE_SIGMA] ** 2  # sigma_f^2
    b_var = P[_P_SHADOW_SIGMA] ** 2  # sigma_b^2
    a_var = max(P[_P_A_SIGMA] ** 2, 1e-6)  # sigma_A^2
    h2 = P[_P_H] ** 2
    if samples[i] == 0:
        # Initialize: d = 10^((A - r) / (10 n)), the along-road x = sqrt(d^2 - h^2) (>= 1 m),
        # theta_0 = ln x, A_0 = A, b_0 = 0.
        d = 10.0 ** ((P[_P_A] - r) / (10.0 * n_exp))
        d0 = _mx(math.sqrt(_mx(d * d - h2, 0.0)), 1.0)
        th0 = math.log(d0)
        # theta_0 = c (A + b + e - r): var = c^2 (sA^2 + sb^2 + sf^2), cov(theta, A) = c sA^2, ...
        tt = c * c * (a_var + b_var + f_var)
        for hyp in range(2):
            x[0, hyp, i] = th0
            x[1, hyp, i] = P[_P_A]
            x[2, hyp, i] = 0.0
            pc[0, hyp, i] = tt
            pc[1, hyp, i] = c * a_var
            pc[2, hyp, i] = c * b_var
            pc[3, hyp, i] = a_var
            pc[4, hyp, i] = 0.0
            pc[5, hyp, i] = b_var
        s0[i] = s
        peak_rssi[i] = -math.inf
        smooth[i] = r
        smooth_lag[i] = 0.0
    else:
        _ekf(i, s, r, x, pc, s0, last_s, llr, peak_fixed, P, f_var, b_var, h2)
        # Smooth over distance for the peak detector: fast fading averages out
        # over metres, not over samples (a slow vehicle takes many per metre).
        # alpha = min(1 - exp(-ds / L_s), alpha_max); y += alpha (r - y);
        # its mean delay lag = (1 - alpha) (lag + ds) [m].
        step_m = abs(s - last_s[i])
        alpha = _mn(1.0 - math.exp(-step_m / P[_P_PEAK_SMOOTH]), P[_P_PEAK_ALPHA])
        smooth[i] += alpha * (r - smooth[i])
        smooth_lag[i] = (1.0 - alpha) * (smooth_lag[i] + step_m)
    samples[i] += 1
    last_s[i] = s
    _peak(
        i, s, x, pc, s0, llr, peak_rssi, peak_s, peak_fixed, smooth, cand_s, peak_rise,
        smooth_lag, ring_s, ring_dbm, ring_head, ring_last, P,
    )  # fmt: skip


@jit_inline
def _ekf(
    i: int,
    s: float,
    r: float,
    x: Any,
    pc: Any,
    s0: Any,
    last_s: Any,
    llr: Any,
    peak_fixed: Any,
    P: Any,
    f_var: float,
    b_var: float,
    h2: float,
) -> None:
    """One predict and update of both hypotheses of row ``i``, and the likelihood ratio."""
    n_exp = P[_P_N]
    travel = abs(s - last_s[i])
    rho = math.exp(-travel / P[_P_DECORR])  # Gudmundson: rho = exp(-ds / L_c)
    q_a = P[_P_DRIFT] ** 2  # random walk of A per sample
    ds = s - s0[i]
    llr_old = llr[i]
    frozen_ahead = bool(peak_fixed[i])
    ll0 = 0.0
    ll1 = 0.0
    for hyp in range(2):
        sign = 1.0 if hyp == 0 else -1.0  # D = s0 + sign e^theta
        th = x[0, hyp, i]
        a = x[1, hyp, i]
        b = x[2, hyp, i]
        ptt = pc[0, hyp, i]
        pta = pc[1, hyp, i]
        ptb = pc[2, hyp, i]
        paa = pc[3, hyp, i]
        pab = pc[4, hyp, i]
        pbb = pc[5, hyp, i]
        # Predict, F = diag(1, 1, rho), Q = diag(0, q_a, (1 - rho^2) sigma_b^2):
        # the shadowing decays toward 0, its variance toward sigma_b^2.
        b = rho * b  # b- = rho b
        ptb = rho * ptb  # P- = F P F^T + Q, entry by entry
        pab = rho * pab
        pbb = rho * rho * pbb + (1.0 - rho * rho) * b_var
        paa = paa + q_a
        # Measurement h(x) = A + b - 5 n log10(x_r^2 + h^2), with x_r = D - s the
        # RSU's along-road offset from the vehicle.
        e = math.exp(th)
        xr = sign * e - ds
        q = xr * xr + h2
        pred = a + b - 5.0 * n_exp * math.log10(q)
        # H = [dh/dtheta, 1, 1], dh/dtheta = -(10 n / ln 10) x_r (sign e^theta) / q
        ht = -(10.0 * n_exp / LN10) * xr * sign * e / q
        innov = r - pred  # nu = r - h(x-)
        # P H^T with H = [ht, 1, 1]
        pht = ptt * ht + pta + ptb
        pha = pta * ht + paa + pab
        phb = ptb * ht + pab + pbb
        s_var = pht * ht + pha + phb + f_var  # S = H P H^T + sigma_f^2
        lim = P[_P_GATE] * math.sqrt(s_var)
        y = _clip(innov, -lim, lim)  # nu clipped at gate_sigma sqrt(S) (deep fades)
        inv = 1.0 / s_var
        ll = -0.5 * (y * y * inv + math.log(s_var))  # ln N(nu; 0, S) + const
        # The "ahead" state is not updated after the peak fix, nor near the
        # estimated RSU, where the model's gradient flips sign and the
        # linearization misleads; while it is frozen the likelihood ratio is
        # not advanced either (a frozen filter against an adapting one is no
        # fair test).
        if hyp == 0:
            ll0 = ll
            if P[_P_NEAR_FREEZE] > 0.0:
                frozen_ahead = frozen_ahead or (abs(xr) < P[_P_NEAR_FREEZE] and llr_old > 0.0)
            w = 0.0 if frozen_ahead else inv
        else:
            ll1 = ll
            w = inv
        g = y * w
        # x+ = x- + K nu, K = P H^T / S; theta kept in [0, 12] (1 m .. 160 km)
        x[0, hyp, i] = _clip(th + pht * g, 0.0, 12.0)
        x[1, hyp, i] = a + pha * g
        x[2, hyp, i] = b + phb * g
        # P+ = P- - (P H^T)(P H^T)^T / S, diagonal floored
        pc[0, hyp, i] = _mx(ptt - pht * pht * w, 1e-8)
        pc[1, hyp, i] = pta - pht * pha * w
        pc[2, hyp, i] = ptb - pht * phb * w
        pc[3, hyp, i] = _mx(paa - pha * pha * w, 1e-6)
        pc[4, hyp, i] = pab - pha * phb * w
        pc[5, hyp, i] = _mx(pbb - phb * phb * w, 1e-6)
    # SPRT: llr += ln p(nu | ahead) - ln p(nu | behind), clipped at +-llr_cap
    step_llr = 0.0 if frozen_ahead else ll0 - ll1
    llr[i] = _clip(llr_old + step_llr, -P[_P_LLR_CAP], P[_P_LLR_CAP])


@jit_inline
def _peak(
    i: int,
    s: float,
    x: Any,
    pc: Any,
    s0: Any,
    llr: Any,
    peak_rssi: Any,
    peak_s: Any,
    peak_fixed: Any,
    smooth: Any,
    cand_s: Any,
    peak_rise: Any,
    smooth_lag: Any,
    ring_s: Any,
    ring_dbm: Any,
    ring_head: Any,
    ring_last: Any,
    P: Any,
) -> None:
    """The RSSI peak as a position fix (see :class:`FitParams`), row ``i``."""
    f = smooth[i]
    higher = f > peak_rssi[i] and not peak_fixed[i]
    if higher:
        peak_rssi[i] = f
        # The exponential smoother lags behind the vehicle by its mean delay.
        peak_s[i] = s - smooth_lag[i]
    if s - ring_last[i] >= RING_STEP_M:
        slot = ring_head[i]
        ring_s[slot, i] = s
        ring_dbm[slot, i] = f
        ring_head[i] = (slot + 1) % ring_s.shape[0]
        ring_last[i] = s
    # A shadowing dip recovers, a pass keeps falling: a candidate is dropped
    # when the RSSI climbs back to within half the drop of the peak.
    if f > peak_rssi[i] - 0.5 * P[_P_PEAK_DROP] or higher:
        cand_s[i] = math.nan
    # A fix: filtered RSSI well below its maximum, the vehicle well past it,
    # the ahead hypothesis winning, and the filter agreeing roughly.
    e0 = math.exp(x[0, 0, i])
    rsu = s0[i] + e0
    gate_var = e0 * e0 * pc[0, 0, i]  # var D ~ e^(2 theta) P_tt (delta method)
    at = peak_s[i] - P[_P_PEAK_OFFSET]
    # A shadowing maximum far out is weaker than the pass: the peak must be at
    # least as strong as the model (with this vehicle's intercept) says the
    # RSSI is ``peak_level_m`` from the RSU.
    level = x[1, 0, i] - 10.0 * P[_P_N] * math.log10(P[_P_PEAK_LEVEL])
    gate = P[_P_GATE]
    cand = (
        not peak_fixed[i]
        and f <= peak_rssi[i] - P[_P_PEAK_DROP]
        and s - peak_s[i] >= P[_P_PEAK_TRAVEL]
        and llr[i] > 0.0
        and abs(rsu - at) <= P[_P_PEAK_GATE]
        and peak_rssi[i] >= level
        and (
            P[_P_CHI2] == 0.0 or (rsu - at) ** 2 <= gate * gate * (gate_var + P[_P_PEAK_SIGMA] ** 2)
        )
        and at > s0[i] + 1.0
    )
    if cand and math.isnan(cand_s[i]):
        # How much the RSSI rose into the maximum: the smoothed RSSI at least
        # ``peak_min_travel_m`` before it, from the ring sampled every
        # ``RING_STEP_M`` (a pass rises as steeply as it falls; a shadowing
        # maximum seldom does both).
        cut = peak_s[i] - P[_P_PEAK_TRAVEL]
        best = -math.inf
        k = 0
        back = False
        for j in range(ring_s.shape[0]):
            if ring_s[j, i] <= cut:
                if not back or ring_s[j, i] > best:
                    best = ring_s[j, i]
                    k = j
                back = True
        rise = peak_rssi[i] - ring_dbm[k, i] if back else 0.0
        peak_rise[i] = rise
        if rise >= P[_P_PEAK_RISE]:
            cand_s[i] = s
    if not (cand and s - cand_s[i] >= P[_P_PEAK_CONFIRM]):
        return
    # The fix, a linear measurement of theta: z = ln(s_peak - s0), H = [1, 0, 0],
    # R = (peak_sigma / e)^2 (the delta method: sd of ln e = sd of e / e).
    e = at - s0[i]
    z = math.log(e)
    r_fix = (P[_P_PEAK_SIGMA] / e) ** 2
    ph0 = pc[0, 0, i]  # P H^T = first column of P
    ph1 = pc[1, 0, i]
    ph2 = pc[2, 0, i]
    s_var = ph0 + r_fix  # S = P_tt + R
    y = z - x[0, 0, i]  # nu = z - theta
    x[0, 0, i] += ph0 * (y / s_var)  # x += P H^T nu / S
    x[1, 0, i] += ph1 * (y / s_var)
    x[2, 0, i] += ph2 * (y / s_var)
    pc[0, 0, i] -= ph0 * ph0 / s_var  # P -= (P H^T)(P H^T)^T / S
    pc[1, 0, i] -= ph0 * ph1 / s_var
    pc[2, 0, i] -= ph0 * ph2 / s_var
    pc[3, 0, i] -= ph1 * ph1 / s_var
    pc[4, 0, i] -= ph1 * ph2 / s_var
    pc[5, 0, i] -= ph2 * ph2 / s_var
    pc[0, 0, i] = _mx(pc[0, 0, i], 1e-8)
    peak_fixed[i] = True


@jit
def _update_rows(
    mask: Any,
    odometer: Any,
    rssi: Any,
    x: Any,
    pc: Any,
    s0: Any,
    last_s: Any,
    llr: Any,
    samples: Any,
    peak_rssi: Any,
    peak_s: Any,
    peak_fixed: Any,
    smooth: Any,
    cand_s: Any,
    peak_rise: Any,
    smooth_lag: Any,
    ring_s: Any,
    ring_dbm: Any,
    ring_head: Any,
    ring_last: Any,
    P: Any,
) -> None:
    """:func:`_update` on every row where ``mask`` is true."""
    for i in range(mask.shape[0]):
        if mask[i]:
            _update(
                i, odometer[i], rssi[i], x, pc, s0, last_s, llr, samples, peak_rssi, peak_s,
                peak_fixed, smooth, cand_s, peak_rise, smooth_lag, ring_s, ring_dbm, ring_head,
                ring_last, P,
            )  # fmt: skip


@jit_inline
def _direction(
    i: int, threshold: float, x: Any, s0: Any, last_s: Any, llr: Any, samples: Any, peak_fixed: Any
) -> int:
    """+1 approaching, -1 departing or passed, 0 undecided (:meth:`RangeBank.direction`)."""
    if samples[i] == 0:
        return 0
    ahead = llr[i] > threshold
    behind = llr[i] < -threshold
    pos = s0[i] + math.exp(x[0, 0, i])
    fixed = bool(peak_fixed[i])
    passed = (ahead or fixed) and (fixed or pos < last_s[i])
    if passed or behind:
        return -1
    return 1 if ahead else 0


@jit_inline
def _position(
    i: int, k_sigma: float, floor_m: float, x: Any, pc: Any, s0: Any, samples: Any, peak_fixed: Any
) -> tuple[float, float, float, float]:
    """Median, sigma, low and high bound of row ``i``'s RSU position [m] (``rsu_position_m``)."""
    if samples[i] == 0:
        return math.nan, math.nan, math.nan, math.nan
    e = math.exp(x[0, 0, i])
    # Model error the filter does not know about: a floor on the position's
    # spread (the peak fix's own spread already includes it).
    floor = 0.0 if peak_fixed[i] else floor_m
    sd = math.sqrt(pc[0, 0, i] + (floor / _mx(e, 1.0)) ** 2)  # sd of theta, floor included
    return (
        s0[i] + e,  # median s0 + e^theta
        e * sd,  # sigma_D ~ e^theta sd_theta
        s0[i] + e * math.exp(-k_sigma * sd),  # s0 + e^(theta - k sd)
        s0[i] + e * math.exp(k_sigma * sd),  # s0 + e^(theta + k sd)
    )


@jit
def _readout_rows(
    k_sigma: float,
    threshold: float,
    floor_m: float,
    x: Any,
    pc: Any,
    s0: Any,
    last_s: Any,
    llr: Any,
    samples: Any,
    peak_fixed: Any,
    pos: Any,
    sig: Any,
    low: Any,
    high: Any,
    direction: Any,
) -> None:
    """Position bounds and direction of every row (``rsu_position_m``, ``direction``)."""
    for i in range(pos.shape[0]):
        pos[i], sig[i], low[i], high[i] = _position(
            i, k_sigma, floor_m, x, pc, s0, samples, peak_fixed
        )
        direction[i] = _direction(i, threshold, x, s0, last_s, llr, samples, peak_fixed)


@dataclass
class RangeBank:
    """Per-vehicle state of the ``fit`` estimator (structure of arrays).

    Each hypothesis is an extended Kalman filter over three states,
    :math:`x = (\\theta, A, b)`:

    - :math:`\\theta = \\ln |D - s_0|`, the log of the RSU's distance from the
      first-heard position, with :math:`D = s_0 \\pm e^{\\theta}` (+ for
      "ahead", index 0; - for "behind", index 1). The log makes the first,
      very uncertain, distance (RSSI errors are multiplicative in distance)
      nearly Gaussian, so the filter linearizes well from the first sample
      on, and each hypothesis stays on its side of :math:`s_0` by construction;
    - :math:`A`, the vehicle's intercept (a slow random walk);
    - :math:`b`, the shadowing, a first-order Gauss-Markov process over the
      distance travelled, :math:`b_k = \\rho b_{k-1} + w_k`,
      :math:`\\rho = e^{-\\Delta s/L_c}` (Gudmundson 1991), so correlated
      samples are not mistaken for independent evidence.

    Measurement: :math:`r_k = A + b_k - 5 n \\log_{10}((D - s_k)^2 + h^2) + e_k`,
    :math:`e_k \\sim \\mathcal N(0, \\sigma_f^2)` (fast fading).

    Predict over the distance :math:`\\Delta s` travelled since the last sample,
    with :math:`F = \\mathrm{diag}(1, 1, \\rho)` and
    :math:`Q = \\mathrm{diag}(0, q_A, (1 - \\rho^2)\\sigma_b^2)`:

    .. math::

        x^- = F x, \\qquad P^- = F P F^T + Q

    Update with the linearized measurement :math:`H = [\\partial h/\\partial\\theta, 1, 1]`:

    .. math::

        \\nu = r_k - h(x^-), \\quad S = H P^- H^T + \\sigma_f^2, \\quad
        K = P^- H^T / S, \\quad x = x^- + K \\nu, \\quad P = P^- - K S K^T

    with :math:`\\nu` clipped at ``gate_sigma`` :math:`\\sqrt S`. The direction
    test adds :math:`\\ln \\mathcal N(\\nu_{ahead}; 0, S_{ahead}) -
    \\ln \\mathcal N(\\nu_{behind}; 0, S_{behind})` to ``llr`` per sample.

    Attributes
    ----------
    x
        States per hypothesis, shape ``(3, 2, n)``: theta [ln m], A [dBm], b [dB].
    p
        Upper-triangle covariance entries per hypothesis, shape ``(6, 2, n)``,
        order ``tt, ta, tb, aa, ab, bb``.
    s0_m
        Odometer at the first sample, shape ``(n,)`` [m].
    last_s_m
        Odometer at the last sample, shape ``(n,)`` [m].
    llr
        Log-likelihood ratio ahead vs behind, shape ``(n,)`` [-].
    samples
        Samples since reset, shape ``(n,)``.
    peak_rssi_dbm, peak_s_m
        Maximum of the distance-smoothed RSSI and where it occurred [dBm, m].
    peak_fixed
        Whether the peak fix has been fused (the position is then frozen).
    smooth_dbm
        RSSI smoothed over distance (exponential, length ``peak_smoothing_m``) [dBm].
    cand_s_m
        Odometer where the current peak candidate met the drop test, NaN if none [m].
    peak_rise_db
        Rise of the smoothed RSSI into the current maximum [dB].
    smooth_lag_m
        Mean delay of the smoother, in metres travelled [m].
    ring_s_m, ring_dbm, ring_head, ring_last_s_m
        A ring of ``RING_SLOTS`` (odometer, smoothed RSSI) pairs taken every
        ``RING_STEP_M``, shape ``(RING_SLOTS, n)`` (bounded history for the
        rise test).
    position_floor_m
        Standard deviation added to the filter's own for model error in the
        reported bounds [m] (from :attr:`FitParams.position_floor_m`).
    """

    x: FloatArray
    p: FloatArray
    s0_m: FloatArray
    last_s_m: FloatArray
    llr: FloatArray
    samples: IntArray
    peak_rssi_dbm: FloatArray
    peak_s_m: FloatArray
    peak_fixed: BoolArray
    smooth_dbm: FloatArray
    cand_s_m: FloatArray
    peak_rise_db: FloatArray
    smooth_lag_m: FloatArray
    ring_s_m: FloatArray
    ring_dbm: FloatArray
    ring_head: IntArray
    ring_last_s_m: FloatArray
    position_floor_m: float = 5.0

    @classmethod
    def empty(cls, n: int, fit: FitParams | None = None) -> RangeBank:
        """Allocate the state of ``n`` vehicles (all reset)."""
        return cls(
            x=np.zeros((3, 2, n)),
            p=np.zeros((6, 2, n)),
            s0_m=np.zeros(n),
            last_s_m=np.zeros(n),
            llr=np.zeros(n),
            samples=np.zeros(n, dtype=np.int64),
            peak_rssi_dbm=np.full(n, -np.inf),
            peak_s_m=np.zeros(n),
            peak_fixed=np.zeros(n, dtype=np.bool_),
            smooth_dbm=np.zeros(n),
            cand_s_m=np.full(n, np.nan),
            peak_rise_db=np.zeros(n),
            smooth_lag_m=np.zeros(n),
            ring_s_m=np.full((RING_SLOTS, n), np.inf),
            ring_dbm=np.zeros((RING_SLOTS, n)),
            ring_head=np.zeros(n, dtype=np.int64),
            ring_last_s_m=np.full(n, -np.inf),
            position_floor_m=(fit or FitParams()).position_floor_m,
        )

    @property
    def theta(self) -> FloatArray:
        """:math:`\\theta` per hypothesis, shape ``(2, n)`` (a view)."""
        return np.asarray(self.x[0])

    def reset(self, mask: BoolArray) -> None:
        """Forget the track of the vehicles where ``mask`` is true."""
        _reset_rows(
            np.asarray(mask, dtype=np.bool_), self.samples, self.llr, self.peak_rssi_dbm,
            self.peak_fixed, self.cand_s_m, self.peak_rise_db, self.ring_s_m, self.ring_last_s_m,
        )  # fmt: skip

    def update(
        self,
        mask: BoolArray,
        odometer_m: FloatArray,
        rssi_dbm: FloatArray,
        model: PathLossModel,
        fit: FitParams,
    ) -> None:
        """Advance the vehicles where ``mask`` is true by one RSSI sample.

        Parameters
        ----------
        mask
            Vehicles with a new sample, shape ``(n,)``.
        odometer_m
            Odometer at the sample, shape ``(n,)`` [m].
        rssi_dbm
            Raw RSSI of the sample, shape ``(n,)`` [dBm] (the filter uses raw
            samples: the FIR output's errors are correlated).
        model, fit
            Path-loss model and tuning.
        """
        _update_rows(
            np.asarray(mask, dtype=np.bool_),
            np.asarray(odometer_m, dtype=np.float64),
            np.asarray(rssi_dbm, dtype=np.float64),
            self.x, self.p, self.s0_m, self.last_s_m, self.llr, self.samples,
            self.peak_rssi_dbm, self.peak_s_m, self.peak_fixed, self.smooth_dbm, self.cand_s_m,
            self.peak_rise_db, self.smooth_lag_m, self.ring_s_m, self.ring_dbm, self.ring_head,
            self.ring_last_s_m, _pack(model, fit),
        )  # fmt: skip

    # -- read-outs ------------------------------------------------------------
    def _readout(
        self, k_sigma: float, threshold: float
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, npt.NDArray[np.int8]]:
        n = self.llr.shape[0]
        pos, sig, low, high = (np.empty(n) for _ in range(4))
        direction = np.empty(n, dtype=np.int8)
        _readout_rows(
            float(k_sigma), float(threshold), float(self.position_floor_m),
            self.x, self.p, self.s0_m, self.last_s_m, self.llr, self.samples, self.peak_fixed,
            pos, sig, low, high, direction,
        )  # fmt: skip
        return pos, sig, low, high, direction

    def direction(self, threshold: float) -> npt.NDArray[np.int8]:
        """Direction relative to the RSU from the likelihood test, shape ``(n,)``.

        +1: the "ahead" hypothesis wins (llr > threshold) and the RSU is still
        ahead; -1: the "behind" hypothesis wins, or the RSU has been passed;
        0: undecided or no samples.
        """
        return self._readout(0.0, threshold)[4]

    def rsu_position_m(
        self, k_sigma: float = 2.0
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """RSU position on the odometer axis under the "ahead" hypothesis [m].

        Parameters
        ----------
        k_sigma
            Width of the bounds in standard deviations of :math:`\\theta` [-].

        Returns
        -------
        (position, sigma, low, high)
            Median position :math:`s_0 + e^{\\theta}`, its standard deviation
            by the delta method :math:`e^{\\theta}\\sqrt{P_{\\theta\\theta}}`
            (with ``position_floor_m`` added in quadrature until the peak fix),
            and the ``k_sigma`` bounds :math:`s_0 + e^{\\theta \\mp k\\sqrt{P_{\\theta\\theta}}}`
            (the log-normal quantiles: never behind the first-heard position).
            NaN for vehicles without samples. Shapes ``(n,)``.
        """
        pos, sig, low, high, _ = self._readout(k_sigma, 0.0)
        return pos, sig, low, high
