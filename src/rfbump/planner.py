"""Site planner: where an RSU must stand so that vehicles reach the bump speed.

Pure (no I/O): ``rfbump plan`` is its edge. Geometry along the approach, in
the direction of travel::

    first reception        trigger (RSSI = -48 dBm)     RSU            bump site
    ---|-----------------------|---------------------------|---------------|---->
       <-- link distance (400 m) from the RSU -->
                               <- trigger distance (19.8 m) ->
                               <------------- braking distance (to 6 km/h) ---->

Braking starts at the trigger point and must end, at the bump speed, at the
bump site. Hence the RSU stands ``braking distance - trigger distance``
before the bump. The vehicle must have heard the beacon for the RSSI
acquisition time (10 s) before it reaches the trigger point.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

from rfbump import paper
from rfbump.errors import ParameterError
from rfbump.physics import kinematics
from rfbump.radio import link_budget
from rfbump.units import kmh_to_mps, mps_to_kmh


@dataclass(frozen=True)
class SitePlan:
    """The planner's result for one design speed (SI inside, km/h only for display).

    Attributes
    ----------
    speed_kmh, bump_speed_kmh
        Approach and bump speeds [km/h] (echoed inputs).
    decel_mps2
        Deceleration demanded of the vehicle [m/s^2].
    friction_decel_mps2
        What the tyre-road friction allows, :math:`\\mu g` [m/s^2].
    stopping_distance_m
        Braking distance from the approach speed to the bump speed [m].
    braking_start_before_bump_m
        Where braking must start, measured back from the bump site [m].
    trigger_distance_from_rsu_m
        Where the trigger RSSI is reached, measured back from the RSU [m].
    rsu_before_bump_m
        Where the RSU must stand, measured back from the bump site [m]
        (negative: beyond the bump).
    first_reception_from_rsu_m
        Design first-reception distance (the link distance) [m].
    time_to_braking_point_s
        Time from first reception to the braking point at the approach speed [s].
    required_link_range_m
        Distance needed before the RSU: trigger distance plus the distance
        covered during the acquisition time [m].
    max_range_m
        Distance where the link margin reaches zero [m].
    link_margin_first_reception_db
        Link margin at first reception [dB].
    warnings
        Plain-language warnings an engineer acts on (empty when all is well).
    comfortable_plan
        The same site planned at the comfortable deceleration, when the
        demanded one exceeds it; else None.
    """

    speed_kmh: float
    bump_speed_kmh: float
    decel_mps2: float
    friction_decel_mps2: float
    stopping_distance_m: float
    braking_start_before_bump_m: float
    trigger_rssi_dbm: float
    trigger_distance_from_rsu_m: float
    rsu_before_bump_m: float
    first_reception_from_rsu_m: float
    time_to_braking_point_s: float
    acquisition_s: float
    required_link_range_m: float
    max_range_m: float
    link_margin_first_reception_db: float
    warnings: tuple[str, ...] = ()
    comfortable_plan: SitePlan | None = field(default=None)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict for JSON (``warnings`` as a list, nested comfortable plan)."""
        d = asdict(self)
        d["warnings"] = list(self.warnings)
        if self.comfortable_plan is not None:
            d["comfortable_plan"] = self.comfortable_plan.to_dict()
        return d


def _checked_decel(
    speed_mps: float, mu: float, g_mps2: float, decel_mps2: float | None, bump_speed_mps: float,
    trigger_rssi_dbm: float, acquisition_s: float, comfort_decel_mps2: float,
) -> tuple[float, float]:  # fmt: skip
    """:func:`plan_site`'s inputs checked; returns (friction limit, demanded deceleration)."""
    for name, value in (
        ("speed_mps", speed_mps),
        ("bump_speed_mps", bump_speed_mps),
        ("g_mps2", g_mps2),
        ("comfort_decel_mps2", comfort_decel_mps2),
    ):
        if not math.isfinite(value) or value <= 0.0:
            raise ParameterError(name, value, "a finite number > 0")
    kinematics.check_mu(mu)
    if bump_speed_mps > speed_mps:
        raise ParameterError(
            "bump_speed_mps", bump_speed_mps, f"at most the approach speed ({speed_mps:g} m/s)"
        )
    if not math.isfinite(trigger_rssi_dbm):
        raise ParameterError("trigger_rssi_dbm", trigger_rssi_dbm, "a finite number [dBm]")
    if not math.isfinite(acquisition_s) or acquisition_s < 0.0:
        raise ParameterError("acquisition_s", acquisition_s, "a finite number >= 0 [s]")
    friction = kinematics.effective_decel_mps2(mu, g_mps2)
    decel = friction if decel_mps2 is None else decel_mps2
    if not math.isfinite(decel) or decel <= 0.0:
        raise ParameterError("decel_mps2", decel, "a finite number > 0")
    return friction, decel


def plan_site(
    speed_mps: float,
    *,
    mu: float = paper.MU,
    g_mps2: float = paper.G_MPS2,
    decel_mps2: float | None = None,
    bump_speed_mps: float = kmh_to_mps(paper.BUMP_SPEED_KMH),
    trigger_rssi_dbm: float = paper.REFERENCE_RSSI_DBM,
    acquisition_s: float = paper.RSSI_ACQUISITION_S,
    comfort_decel_mps2: float = paper.COMFORT_DECEL_MPS2,
    params: link_budget.LinkBudgetParams = link_budget.TABLE_II,
    _with_alternative: bool = True,
) -> SitePlan:
    """Plan an RSU site for vehicles approaching at ``speed_mps``.

    Parameters
    ----------
    speed_mps
        Design approach speed [m/s], > 0.
    mu, g_mps2
        Friction coefficient [1] in (0, 1.5] and gravity [m/s^2]; the friction
        limit is :math:`\\mu g`.
    decel_mps2
        Deceleration the limiter demands [m/s^2], > 0; default :math:`\\mu g`.
    bump_speed_mps
        Speed to reach at the bump site [m/s], 0 < v <= speed.
    trigger_rssi_dbm
        RSSI at which the IVU starts braking [dBm]. Paper: -48.
    acquisition_s
        RSSI acquisition time before the trigger [s], >= 0. Paper: 10.
    comfort_decel_mps2
        Comfortable deceleration [m/s^2]; above it a comfortable plan is added.
    params
        Link budget (Table II by default); ``link_distance_m`` is the design
        first-reception distance.

    Returns
    -------
    SitePlan

    Raises
    ------
    ParameterError
        For a non-finite or out-of-range input, or a bump speed above the
        approach speed.
    """
    friction, decel = _checked_decel(
        speed_mps, mu, g_mps2, decel_mps2, bump_speed_mps, trigger_rssi_dbm, acquisition_s,
        comfort_decel_mps2,
    )  # fmt: skip

    brake_m = kinematics.braking_distance_m(speed_mps, decel, bump_speed_mps)
    trigger_m = link_budget.distance_for_rx_power_m(trigger_rssi_dbm, params)
    rsu_m = brake_m - trigger_m
    first_m = params.link_distance_m
    t_brake_point = (first_m - trigger_m) / speed_mps
    needed_m = trigger_m + speed_mps * acquisition_s
    d_max = link_budget.max_range_m(params)
    margin_first = link_budget.link_margin_db(first_m, params)
    speed_kmh = mps_to_kmh(speed_mps)

    warn: list[str] = []
    if d_max < needed_m:
        warn.append(
            f"link range too short: the beacon is heard at most {d_max:.0f} m from the RSU, "
            f"but at {speed_kmh:.0f} km/h the IVU needs {needed_m:.0f} m "
            f"({acquisition_s:g} s of RSSI acquisition plus the {trigger_m:.1f} m trigger "
            "distance); raise transmit power or antenna gain, or lower the design speed"
        )
    if margin_first < 0.0:
        warn.append(
            f"no link at first reception: the margin at {first_m:.0f} m is "
            f"{margin_first:.1f} dB (below the receiver's sensitivity)"
        )
    if t_brake_point < acquisition_s:
        warn.append(
            f"acquisition time does not fit: from first reception at {first_m:.0f} m to the "
            f"braking point a vehicle at {speed_kmh:.0f} km/h has {t_brake_point:.1f} s, "
            f"less than the {acquisition_s:g} s of RSSI acquisition the IVU needs"
        )
    if decel > friction * (1 + 1e-12):
        warn.append(
            f"unsafe: the demanded deceleration {decel:.1f} m/s^2 exceeds what tyre-road "
            f"friction allows (mu*g = {friction:.1f} m/s^2); real vehicles need "
            f"{kinematics.braking_distance_m(speed_mps, friction, bump_speed_mps):.1f} m, "
            f"not {brake_m:.1f} m, and would overrun the bump"
        )
    if decel > comfort_decel_mps2:
        warn.append(
            f"uncomfortable: {decel:.1f} m/s^2 is above the comfortable "
            f"{comfort_decel_mps2:.1f} m/s^2 of highway design (an emergency stop for "
            "occupants, and a rear-end risk); see the comfortable plan"
        )
    if rsu_m < 0.0:
        warn.append(
            f"trigger too early: the trigger RSSI is reached {trigger_m:.1f} m before the RSU, "
            f"more than the {brake_m:.1f} m braking distance, so the RSU would have to stand "
            f"{-rsu_m:.1f} m beyond the bump; raise the trigger RSSI or lower transmit power"
        )
    if mps_to_kmh(bump_speed_mps) > paper.BUMP_SPEED_MAX_KMH + 1e-9:
        warn.append(
            f"bump speed {mps_to_kmh(bump_speed_mps):.0f} km/h is above the paper's "
            f"{paper.BUMP_SPEED_MAX_KMH:.0f} km/h ceiling for a near-zero zone"
        )

    comfortable = None
    if _with_alternative and decel > comfort_decel_mps2:
        comfortable = plan_site(
            speed_mps,
            mu=mu,
            g_mps2=g_mps2,
            decel_mps2=min(comfort_decel_mps2, friction),
            bump_speed_mps=bump_speed_mps,
            trigger_rssi_dbm=trigger_rssi_dbm,
            acquisition_s=acquisition_s,
            comfort_decel_mps2=comfort_decel_mps2,
            params=params,
            _with_alternative=False,
        )
    return SitePlan(
        speed_kmh=round(speed_kmh, 9),
        bump_speed_kmh=mps_to_kmh(bump_speed_mps),
        decel_mps2=decel,
        friction_decel_mps2=friction,
        stopping_distance_m=brake_m,
        braking_start_before_bump_m=brake_m,
        trigger_rssi_dbm=trigger_rssi_dbm,
        trigger_distance_from_rsu_m=trigger_m,
        rsu_before_bump_m=rsu_m,
        first_reception_from_rsu_m=first_m,
        time_to_braking_point_s=t_brake_point,
        acquisition_s=acquisition_s,
        required_link_range_m=needed_m,
        max_range_m=d_max,
        link_margin_first_reception_db=margin_first,
        warnings=tuple(warn),
        comfortable_plan=comfortable,
    )


@dataclass(frozen=True)
class MarkerPlan:
    """Where a position marker (or the RSU, for its pass to be a fix) must stand.

    The IVU begins its braking curve to the zone only once it knows where the
    zone is to within metres: after the marker's pass is confirmed. So the
    marker stands, before the zone start, at least

    .. math::
        d = \\frac{v^2 - v_z^2}{2 a_{plan}} + v\\,t_{lag} + (c + v\\,\\Delta t) + m

    the braking distance at the envelope's planning deceleration, the
    limiter's lag, the detector's confirmation (``c``, its confirmation
    distance and smoothing lag, plus one controller tick) and a margin ``m``
    for the fix's own spread and the odometer's over that distance.

    Attributes
    ----------
    speed_kmh, zone_speed_kmh
        Highest approach speed and the zone speed [km/h].
    plan_decel_mps2, lag_s
        The envelope's planning deceleration [m/s^2] and the limiter's lag [s].
    braking_m, lag_m, confirm_m, margin_m
        The terms of :math:`d` [m].
    marker_before_zone_m
        :math:`d`, rounded up to the next 5 m [m].
    """

    speed_kmh: float
    zone_speed_kmh: float
    plan_decel_mps2: float
    lag_s: float
    braking_m: float
    lag_m: float
    confirm_m: float
    margin_m: float
    marker_before_zone_m: float

    @property
    def lead_before_zone_m(self) -> float:
        """Where the marker group's lead stands, before the zone start [m]."""
        from rfbump.protocol.frame import MARKER_LEAD_M

        return self.marker_before_zone_m + MARKER_LEAD_M

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "lead_before_zone_m": self.lead_before_zone_m}


#: The fix's spread and the odometer's over the marker's distance, allowed for [m].
MARKER_MARGIN_M = 10.0


def plan_marker(
    speed_mps: float,
    *,
    zone_speed_mps: float = kmh_to_mps(paper.BUMP_SPEED_KMH),
    plan_decel_mps2: float = paper.COMFORT_DECEL_MPS2,
    lag_s: float = 0.6,
    tick_s: float = 0.1,
    margin_m: float = MARKER_MARGIN_M,
) -> MarkerPlan:
    """Plan a marker for vehicles approaching at up to ``speed_mps`` (see :class:`MarkerPlan`).

    Raises
    ------
    ParameterError
        For a non-finite or out-of-range input.
    """
    from rfbump.ivu import marker

    for name, value, lo in (
        ("speed_mps", speed_mps, 0.0),
        ("zone_speed_mps", zone_speed_mps, 0.0),
        ("plan_decel_mps2", plan_decel_mps2, 0.0),
    ):
        if not math.isfinite(value) or value <= lo:
            raise ParameterError(name, value, f"a finite number > {lo:g}")
    for name, value in (("lag_s", lag_s), ("tick_s", tick_s), ("margin_m", margin_m)):
        if not math.isfinite(value) or value < 0.0:
            raise ParameterError(name, value, "a finite number >= 0")
    if zone_speed_mps > speed_mps:
        raise ParameterError(
            "zone_speed_mps", zone_speed_mps, f"at most the approach speed ({speed_mps:g} m/s)"
        )
    braking = kinematics.braking_distance_m(speed_mps, plan_decel_mps2, zone_speed_mps)
    lag = speed_mps * lag_s
    confirm = marker.CONFIRM_M + marker.SMOOTH_M + speed_mps * tick_s
    total = braking + lag + confirm + margin_m
    return MarkerPlan(
        speed_kmh=mps_to_kmh(speed_mps),
        zone_speed_kmh=mps_to_kmh(zone_speed_mps),
        plan_decel_mps2=plan_decel_mps2,
        lag_s=lag_s,
        braking_m=braking,
        lag_m=lag,
        confirm_m=confirm,
        margin_m=margin_m,
        marker_before_zone_m=5.0 * math.ceil(total / 5.0 - 1e-9),
    )
