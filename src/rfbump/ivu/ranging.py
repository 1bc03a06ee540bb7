"""Ranging and direction: how far the RSU is, and whether the vehicle approaches it.

Three estimators share one path-loss model (:class:`PathLossModel`):

``threshold`` (the paper's)
    The RSU is taken to be at the reference distance :math:`d_{ref}` the
    moment the filtered RSSI reaches the reference level (-48 dBm); before
    that there is no distance. Direction: sign of the eq. (6) FIR trend.
``inversion``
    Invert the log-distance model sample by sample on the filtered RSSI,
    :math:`\\hat d = 10^{(A - \\bar r)/(10 n)}`. Direction: FIR trend.
``fit`` (this project's)
    All samples of an approach constrain one static unknown, the RSU's
    position :math:`D` along the vehicle's odometer axis :math:`s`. Each raw
    RSSI sample obeys

    .. math::

        r_k = A - 5 n \\log_{10}\\big((D - s_k)^2 + h^2\\big) + e_k,
        \\qquad e_k \\sim \\mathcal N(0, \\sigma^2)

    with the intercept :math:`A` [dBm at 1 m] (unknown per vehicle, prior from
    calibration), the exponent :math:`n` (calibrated), and the RSU's lateral
    offset :math:`h` [m]. An extended Kalman filter over :math:`(D, A)` fits
    it in O(1) per sample per vehicle (a 2x2 covariance, no sample history)
    and gives the uncertainty :math:`\\sigma_D = \\sqrt{P_{DD}}`. Two such
    filters run side by side, one for "the RSU was ahead when first heard"
    (:math:`D > s_0`) and one for "behind" (:math:`D < s_0`); the running
    log-likelihood ratio of their innovations decides the direction (a
    sequential likelihood-ratio test on the same model). The RSSI peak as the
    vehicle passes the RSU is fused as a direct position fix
    :math:`D \\approx s_{peak}` once the filtered RSSI has fallen
    ``peak_drop_db`` below its maximum.

All state lives in :class:`RangeBank`, structure of arrays, one row per
vehicle; every update takes a boolean mask of the rows to advance.

Sources: log-distance path loss (Rappaport, *Wireless Communications*, 2nd
ed., eq. 4.68); EKF (Bar-Shalom et al., *Estimation with Applications to
Tracking and Navigation*, ch. 10); SPRT (Wald, 1945).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from rfbump.errors import ParameterError
from rfbump.ivu import legacy_kernel as kernel

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

LN10 = kernel.LN10

#: The peak detector's bounded history: slots, and odometer step between them [m].
RING_SLOTS = kernel.RING_SLOTS
RING_STEP_M = kernel.RING_STEP_M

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
        ``k_sigma`` peak sigmas before it) [m]; the site survey measures it
        (:func:`rfbump.sim.calibration.peak_caps_m`). 0: the sigmas alone.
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
        kernel.bank_reset_rows(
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
        P = np.zeros(kernel.P_SIZE)
        kernel.pack_model(P, model)
        kernel.pack_fit(P, fit)
        kernel.bank_update_rows(
            np.asarray(mask, dtype=np.bool_),
            np.asarray(odometer_m, dtype=np.float64),
            np.asarray(rssi_dbm, dtype=np.float64),
            self.x, self.p, self.s0_m, self.last_s_m, self.llr, self.samples,
            self.peak_rssi_dbm, self.peak_s_m, self.peak_fixed, self.smooth_dbm, self.cand_s_m,
            self.peak_rise_db, self.smooth_lag_m, self.ring_s_m, self.ring_dbm, self.ring_head,
            self.ring_last_s_m, P,
        )  # fmt: skip

    # -- read-outs ------------------------------------------------------------
    def _readout(
        self, k_sigma: float, threshold: float
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, npt.NDArray[np.int8]]:
        n = self.llr.shape[0]
        pos, sig, low, high = (np.empty(n) for _ in range(4))
        direction = np.empty(n, dtype=np.int8)
        kernel.bank_readout_rows(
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

        Returns
        -------
        (position, sigma, low)
            Median position :math:`s_0 + e^{\theta}`, its standard deviation
            by the delta method :math:`e^{\theta}\\sqrt{P_{\theta\theta}}`,
            and the lower ``k_sigma`` bound :math:`s_0 + e^{\theta - k\\sqrt{P_{\theta\theta}}}`
            (the log-normal quantile: never behind the first-heard position).
            NaN for vehicles without samples. Shapes ``(n,)``.
        """
        pos, sig, low, high, _ = self._readout(k_sigma, 0.0)
        return pos, sig, low, high
