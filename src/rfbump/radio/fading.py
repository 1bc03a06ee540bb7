"""Small-scale fading: power gain of one frame, in dB (mean power 1, i.e. 0 dB).

Frames are 100 ms apart while the channel's coherence time at 2.4 GHz and
highway speed is a few milliseconds (:math:`T_c \\approx 0.423\\, c/(v f)`,
1.6 ms at 120 km/h), so draws are independent frame to frame.

- Rician with K factor :math:`K` (linear):
  :math:`h = \\sqrt{K/(K+1)} + \\sqrt{1/(K+1)}\\,\\mathcal{CN}(0,1)`, gain :math:`|h|^2`;
- Rayleigh: Rician with :math:`K = 0` (gain exponential, mean 1);
- Nakagami-m: gain :math:`\\sim \\Gamma(m, 1/m)` (Nakagami 1960; Rayleigh at m = 1).

Source: Goldsmith, *Wireless Communications*, sec. 3.2.1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from rfbump.errors import ParameterError

FloatArray = npt.NDArray[np.float64]

FADING_MODELS = ("none", "rician", "rayleigh", "nakagami")


@dataclass(frozen=True)
class FadingParams:
    """Small-scale fading model.

    Attributes
    ----------
    model
        One of :data:`FADING_MODELS`.
    k_factor_db
        Rician K factor [dB] (ratio of the direct to the scattered power).
    nakagami_m
        Nakagami shape :math:`m \\ge 0.5` [-].
    """

    model: str = "none"
    k_factor_db: float = 6.0
    nakagami_m: float = 1.0

    def __post_init__(self) -> None:
        if self.model not in FADING_MODELS:
            raise ParameterError("channel.fading", self.model, ", ".join(FADING_MODELS))
        if not (-30.0 <= self.k_factor_db <= 40.0):
            raise ParameterError("channel.k_factor_db", self.k_factor_db, "[-30, 40] dB")
        if not (0.5 <= self.nakagami_m <= 100.0):
            raise ParameterError("channel.nakagami_m", self.nakagami_m, "[0.5, 100]")


def rician_los_scatter(k_linear: float) -> tuple[float, float]:
    """Direct amplitude and scatter deviation of a Rician channel of mean power 1.

    :math:`h = \\sqrt{K/(K+1)} + \\sqrt{1/(2(K+1))}\\,(z_1 + j z_2)` with
    :math:`z_i \\sim \\mathcal N(0, 1)`; returns the two coefficients.
    """
    return float(np.sqrt(k_linear / (k_linear + 1.0))), float(np.sqrt(0.5 / (k_linear + 1.0)))


def rician_k_linear(params: FadingParams) -> float:
    """Linear K factor of a Rician or Rayleigh (K = 0) model [-]."""
    return 0.0 if params.model == "rayleigh" else float(10.0 ** (params.k_factor_db / 10.0))


def rician_gain(n: int, k_linear: float, rng: np.random.Generator) -> FloatArray:
    """Power gains :math:`|h|^2` of a Rician channel with mean 1, shape (n,)."""
    los, scatter = rician_los_scatter(k_linear)
    z = rng.standard_normal((2, n))
    re = los + scatter * z[0]
    im = scatter * z[1]
    return np.asarray(re * re + im * im)


def fading_db(params: FadingParams, n: int, rng: np.random.Generator) -> FloatArray:
    """Draw ``n`` independent fading gains [dB] of the model, shape (n,)."""
    if params.model == "none" or n == 0:
        return np.zeros(n)
    if params.model == "nakagami":
        gain = rng.gamma(params.nakagami_m, 1.0 / params.nakagami_m, n)
    else:
        gain = rician_gain(n, rician_k_linear(params), rng)
    return np.asarray(10.0 * np.log10(np.maximum(gain, 1e-12)))


def fading_db_quantile(params: FadingParams, u: FloatArray) -> FloatArray:
    """The quantile function of the model's gain in dB at probabilities ``u`` (shape of ``u``).

    Rician power gain with mean 1: :math:`|h|^2 = X / (2(K+1))` with
    :math:`X` noncentral chi-square of 2 degrees of freedom and noncentrality
    :math:`2K` (Rayleigh: :math:`K = 0`, an exponential); Nakagami-m:
    :math:`\\Gamma(m, 1/m)`. For sampling by inverse CDF
    (:func:`rfbump.sim.draws.quantile_table`).
    """
    from scipy import stats

    p = np.asarray(u, dtype=np.float64)
    if params.model == "none":
        return np.zeros_like(p)
    if params.model == "nakagami":
        m = params.nakagami_m
        gain = stats.gamma.ppf(p, m, scale=1.0 / m)
    else:
        k = rician_k_linear(params)
        gain = -np.log1p(-p) if k == 0.0 else stats.ncx2.ppf(p, 2.0, 2.0 * k) / (2.0 * (k + 1.0))
    return np.asarray(10.0 * np.log10(np.maximum(gain, 1e-12)))
