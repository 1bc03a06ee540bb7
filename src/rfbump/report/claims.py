"""Recompute every numeric claim of the paper and say where it differs.

Pure computation (no I/O): :func:`compute_claims` returns one
:class:`ClaimResult` per :data:`rfbump.paper.CLAIMS` entry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from rfbump import paper
from rfbump.physics import kinematics
from rfbump.radio import link_budget
from rfbump.units import kmh_to_mps

STATUS_MATCH = "match"
STATUS_DIFFERS = "differs"


@dataclass(frozen=True)
class ClaimResult:
    """A paper claim next to the value rfbump computes from the paper's own model."""

    id: str
    description: str
    paper_value: float
    computed_value: float
    unit: str
    status: str
    source: str
    explanation: str
    reconstructed: bool

    def to_dict(self) -> dict[str, Any]:
        """Plain dict, rounded for reading (6 significant digits)."""
        return {
            "id": self.id,
            "description": self.description,
            "paper_value": self.paper_value,
            "computed_value": float(f"{self.computed_value:.6g}"),
            "unit": self.unit,
            "status": self.status,
            "explanation": self.explanation,
            "source": self.source,
            "paper_value_reconstructed": self.reconstructed,
        }


def table1() -> list[tuple[float, float, float]]:
    """Table I recomputed: rows (speed [km/h], paper time [s], computed time [s]).

    The time from first reception at the 400 m link distance to the RSU,
    :math:`t = d / v`.
    """
    return [
        (v, t, paper.MIN_LINK_RANGE_M / kmh_to_mps(v))
        for v, t in zip(paper.TABLE1_SPEEDS_KMH, paper.TABLE1_TIMES_S, strict=True)
    ]


def _computed_values() -> dict[str, float]:
    u = kmh_to_mps(paper.MAX_SPEED_KMH)
    d0 = paper.MIN_LINK_RANGE_M
    values = {
        "stopping_distance_120kmh_m": kinematics.stopping_distance_m(u),
        "effective_decel_mps2": kinematics.effective_decel_mps2(),
        "fspl_400m_db": link_budget.fspl_db(d0),
        "rx_power_400m_dbm": link_budget.rx_power_dbm(d0),
        "link_margin_400m_db": link_budget.link_margin_db(d0),
        "max_range_m": link_budget.max_range_m(),
        "reference_rssi_distance_m": link_budget.distance_for_rx_power_m(paper.REFERENCE_RSSI_DBM),
        "rsu_rssi_distance_m": link_budget.distance_for_rx_power_m(paper.RSU_AVG_RSSI_DBM),
    }
    for v, _t, t_calc in table1():
        values[f"time_to_rsu_{int(v)}kmh_s"] = t_calc
    return values


def _explanations(values: dict[str, float]) -> dict[str, str]:
    u = kmh_to_mps(paper.MAX_SPEED_KMH)
    v6 = kmh_to_mps(paper.BUMP_SPEED_KMH)
    d_trig = values["reference_rssi_distance_m"]
    margin = values["link_margin_400m_db"]
    brake_to_6 = kinematics.braking_distance_m(u, kinematics.effective_decel_mps2(), v6)
    early = d_trig + paper.RSU_BEFORE_BUMP_M - brake_to_6
    margin_4km = float(link_budget.link_margin_db(4000.0))
    return {
        "stopping_distance_120kmh_m": (
            "eq. (1) with mu*g = 7 m/s^2 gives 79.4 m; the paper rounds it up to 80 m "
            f"(braking only to 6 km/h takes {brake_to_6:.1f} m). With the 10 m/s^2 the "
            f"text uses as the deceleration it would be "
            f"{kinematics.braking_distance_m(u, paper.G_MPS2):.1f} m."
        ),
        "effective_decel_mps2": (
            "the paper's deceleration is mu*g = 0.7 x 10 = 7 m/s^2; 10 m/s^2 is g itself "
            "(and more than any tyre-road friction of 0.7 allows)."
        ),
        "fspl_400m_db": "eq. (3) at 400 m and 2.4 GHz: 92.09 dB, printed rounded as 92.1 dB.",
        "rx_power_400m_dbm": (
            "eq. (4) with Table II: 10 + 15 - 5 - 92.09 - 5 + 8 - 5 = -74.09 dBm. The paper "
            "prints no total; -74.1 dBm is the sum of its Table II rows."
        ),
        "link_margin_400m_db": (
            f"eq. (5) with Table II gives {margin:.1f} dB, printed rounded as 16 dB."
        ),
        "max_range_m": (
            f"the margin falls to zero at 400 m x 10^({margin:.1f}/20) = "
            f"{values['max_range_m']:.0f} m, not four kilometres: at 4 km the margin is "
            f"{margin_4km:.1f} dB. Four kilometres would need a 20 dB margin at 400 m "
            "(400 m x 10^(20/20)), i.e. 4 dB more than Table II provides."
        ),
        "time_to_rsu_80kmh_s": (
            "Table I is 400 m divided by the speed; 18.02 s results from rounding 80 km/h "
            "to 22.2 m/s (400/22.2 = 18.02); exactly 22.22 m/s gives 18.00 s."
        ),
        "time_to_rsu_100kmh_s": "Table I is 400 m divided by the speed (27.78 m/s): 14.40 s.",
        "time_to_rsu_120kmh_s": (
            "Table I is 400 m divided by the speed; 12.01 s results from rounding 120 km/h "
            "to 33.3 m/s (400/33.3 = 12.01); exactly 33.33 m/s gives 12.00 s."
        ),
        "reference_rssi_distance_m": (
            f"under the paper's own free-space model -48 dBm is reached {d_trig:.1f} m before "
            f"the RSU, i.e. {d_trig + paper.RSU_BEFORE_BUMP_M:.1f} m before the bump, not at "
            f"the RSU 80 m before it. Braking at 7 m/s^2 from there reaches 6 km/h "
            f"{early:.1f} m before the bump site: early, so safe, but the RSU placement and "
            "the trigger level do not agree."
        ),
        "rsu_rssi_distance_m": (
            f"-40.03 dBm corresponds to {values['rsu_rssi_distance_m']:.1f} m of free-space "
            "path; it is 'at the RSU' only if the lane passes about 8 m from the antenna, an "
            "offset the paper does not state."
        ),
    }


def compute_claims() -> list[ClaimResult]:
    """Recompute every claim in :data:`rfbump.paper.CLAIMS`.

    Returns
    -------
    list of ClaimResult
        In the order of :data:`rfbump.paper.CLAIMS`. ``status`` is ``"match"``
        when the computed value is within the claim's tolerance (the paper's
        rounding), else ``"differs"``.
    """
    values = _computed_values()
    notes = _explanations(values)
    out: list[ClaimResult] = []
    for c in paper.CLAIMS:
        computed = float(values[c.id])
        ok = math.isclose(computed, c.paper_value, abs_tol=c.tolerance)
        out.append(
            ClaimResult(
                id=c.id,
                description=c.description,
                paper_value=c.paper_value,
                computed_value=computed,
                unit=c.unit,
                status=STATUS_MATCH if ok else STATUS_DIFFERS,
                source=c.source,
                explanation=notes.get(c.id, ""),
                reconstructed=c.reconstructed,
            )
        )
    return out
