"""The IVU's operation protocol as an explicit state machine over arrays.

One call, :func:`step`, advances every vehicle of a batch by one tick. The
simulator, the SUMO co-simulation and the runtime daemon all call it; a batch
of one and a batch of a million take the same code path: one compiled pass
over the rows of the structure-of-arrays state (:mod:`rfbump.ivu.kernel`, the
rules' only implementation; O(1) work and memory per vehicle per tick).

Interface
---------
``params = IvuParams()``
    Frozen, validated; defaults are the paper's.
``state = init_state(n, params)``
    Preallocated structure of arrays, one row per vehicle.
``state, commands = step(state, TickInputs(...), params)``
    ``state`` is updated *in place* and returned; ``commands`` holds fresh
    arrays (safe to keep).

:class:`TickInputs` (all arrays of shape ``(n,)``): ``time_s``,
``speed_mps``, ``odometer_m``, ``frame_received`` (a frame of the tracked or
strongest RSU arrived since the last tick; at most one per vehicle per tick,
the caller picks), ``rssi_dbm`` (NaN when none), the payload fields
``zone_speed_kmh``, ``zone_length_m``, ``zone_offset_m`` (distance from the RSU
to the start of the near-zero zone), ``rsu_id``, and the flags ``decoded``
(payload decoded), ``verified`` (signature checked, see the beacon protocol),
``served_direction`` (the beacon's carriageway matches the vehicle's heading)
and ``exempt`` (emergency class). Optional, a second decoded and verified
frame of the tick from another RSU of the served direction (a receiver hears
every RSU in range): ``rssi2_dbm`` (NaN: none), ``rsu2_id`` and its payload
``zone_speed2_kmh``, ``zone_length2_m``, ``zone_offset2_m``; the tracked RSU's
frame counts whichever of the two it is, the other feeds the switch between
RSUs. :meth:`TickInputs.quiet` builds a tick with no frame.

:class:`Commands`: ``limit_mps`` (the speed limit to command), ``state`` and
``prev_state`` (:class:`IvuMode` codes after and before the tick),
``changed``, ``entered`` (bit ``1 << mode`` set for every mode entered during
the tick, in case a vehicle passed through several), ``distance_estimate_m``
(to the start of the zone, NaN if unknown), ``distance_sigma_m``,
``direction`` (+1 approaching the RSU, -1 departing, 0 unknown), ``fallback``
and ``rsu_id``. :func:`transitions` turns a tick's commands into log records.

The state machine (paper Section III.C, Fig. 4)
-----------------------------------------------
::

    LISTENING --frame--> DECODING --payload--> ACQUIRING --approach--> RANGING
                            |                     |  \\--depart--> DEPARTING
                            | (fallback: RSSI     |                  (ignore RSU until
                            |  trend says near)   v                   out of range)
                            +-------------> BRAKING <-- ARMED <-- RANGING
                                              |   braking point reached
                                              v
                                            ZONE  (hold zone speed over zone length, odometry)
                                              |
                                              v
                                            RELEASING (ramp back up) --> RELEASED --> LISTENING
    other carriageway -> IGNORING;  emergency class -> EXEMPT (never limited)

Safety rules (each has a test in ``tests/ivu/test_controller.py``):

1. the commanded limit never falls faster than ``max_decel_mps2`` (paper
   :math:`\\mu g`) below what the vehicle does now:
   :math:`\\min(L_{k-1}, v_k) - L_k \\le a_{max} \\Delta t`;
2. while braking toward a zone the limit never rises, except back up to the
   approach speed before the RSU's RSSI peak (two stages, below);
3. a zone is left after its length by odometry, and any limited episode ends
   after ``beacon_timeout_s`` without a beacon and after ``max_limited_s`` in
   any case (the odometric hold over a zone it leaves ahead ends by odometry,
   and by time as said below);
4. departing vehicles and vehicles on the other carriageway never brake;
5. in the secured profile a frame that fails verification is never acted on
   (and the unauthenticated fallback is off);
6. exempt vehicles are never limited.

Braking point. With the RSU at :math:`D \\pm \\sigma_D` on the odometer axis
and the zone ``zone_offset_m`` beyond it, the conservative zone start is
:math:`z_c = D - k\\sigma_D + o`; braking starts when the distance left,
:math:`z_c - s`, falls to :math:`(v^2 - v_z^2)/(2 a_{plan}) + v\\,t_{lag}`. The
speed updater then commands :math:`L = \\sqrt{v_z^2 + 2 a_{plan} (z_c - s)}`
(eq. (2) solved for the speed at distance :math:`z_c - s` before the zone),
never rising, never below :math:`v_z`, never dropping faster than rule 1. A
planning deceleration below the friction limit leaves room for the estimate
to move closer while braking.

Two stages (issue 5: far from the RSU the position estimate can be 50-180 m
late while claiming a fraction of that; from 120 km/h nothing near the RSU can
then save the zone). With ``two_stage``, braking also starts, and the limit
also follows :math:`\\sqrt{v_a^2 + 2 a_{plan} (z_w - h - s)}`, where
:math:`z_w` is the zone start ``approach_k_sigma`` standard deviations nearer
than the median and :math:`h` is ``approach_hold_m``: the vehicle reaches the
approach speed :math:`v_a` (30 km/h) well before the zone and covers the last
stretch at it, from where the fixes near the RSU (the RSSI peak, the pass) can
still bring it to the zone speed in a few metres. Only a vehicle whose
direction test has called an approach (RANGING or ARMED) starts the first
stage.

Near the RSU and after it (issue 5: a yagi beside the road peaks 19-35 m
*before* its pole, so neither its RSSI peak nor a falling RSSI marks the pole):

- the RSSI smoothed over distance (``pass_smoothing_m``) is watched for its
  maximum; once it has fallen ``near_drop_db`` below it, the RSU is placed at
  the maximum corrected by the site's peak offset (``fit.peak_offset_m``) and
  the estimate is capped there; at or past the maximum (``near_hold_db``
  below it) the estimate may only move closer, never recede with the vehicle;
  a cap whose maximum the smoothed RSSI comes back to (within ``near_drop_db``,
  after a dip 4 dB deeper), past the zone that cap implies, was a fade's and is
  undone (that maximum sets it again only after another dip as deep); with
  two stages, once the smoothed RSSI is ``near_hold_db`` under a maximum near
  the estimate (within ``bound_window_m``), the limit goes no higher than the
  hard profile to the zone that maximum would start, were it the peak; inside
  the estimate's zone with the direction test saying passed, a rising RSSI
  lets the limit up to ``zone_lift_mps`` at most, not the approach speed;
- a departure called on a served-direction RSU whose smoothed maximum, 40 m or
  more into the track, reached the site model's RSSI 100 m from a pole is a pass
  of the pole there (the zone lies past it), not a vehicle leaving it; so is one
  whose maximum came sooner, if a switch to another RSU had ended a track of
  this one with an approach call at most 300 m before this track began;
- once braking or ARMED with a served-direction payload, a falling RSSI is no
  departure; the episode ends only by odometry past the zone's end counted
  from the point where the RSU was passed (the smoothed RSSI ``pass_drop_db``
  below its maximum for ``pass_confirm_m``, less ``pass_credit_m``) and from
  the estimate's late bound, or by the timeouts of rule 3; past the zone so
  counted from the pass, or past the late end of the zone the RSSI's maximum
  implies once the pass is counted, no braking starts;
- in the zone with the RSU passed, the rest of the episode is an odometric
  hold (RELEASING, the limit held at the zone speed to that point; a switch's
  hold still running is extended) and the tracker is free for the next RSU; a
  timeout with the near-peak fix's zone ahead (or the zone of a later maximum
  that superseded the fix) hands that zone to the hold too, which outlasts
  ``max_limited_s`` by the time to cross the rest of the zone at the zone
  speed plus 30 s at most; an RSU released from is remembered
  (``served_memory_m``) and its frames are dropped, unless their RSSI,
  smoothed like the pass detector's, rises 6 dB above the maximum its pass
  was counted from: that pass was a shadowing maximum's, the pole is still
  ahead, and the RSU is tracked again from there in the zone state;
- before braking, another served-direction RSU whose smoothed RSSI is
  ``switch_margin_db`` above the tracked RSU's, both smoothed over
  ``switch_smoothing_m`` (issue 5: comparing one frame with the tracked RSU's
  smoothed level flipped the track between two RSUs 250 m apart every few
  seconds, each flip restarting the acquisition), starts a track on that
  (nearer) RSU; so does it with two stages while braking or in a zone before
  the tracked RSU's peak, the odometric hold keeping the limit where it is;
- a new track of an RSU whose frames, heard while an odometric hold ran for
  another, rose into a maximum (at the site model's RSSI 100 m from a pole or
  above, 40 m or more after they were first heard) and have fallen
  ``near_hold_db`` under it extends that hold over the zone of a pole already
  passed: to ``zone_offset_m`` plus the zone's length past the vehicle, or past
  the maximum's pole estimate if that is later.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from rfbump import paper
from rfbump.errors import ParameterError
from rfbump.ivu import legacy_kernel as kernel
from rfbump.ivu.filters import FirBank
from rfbump.ivu.ranging import ESTIMATOR_NAMES, FitParams, PathLossModel, RangeBank
from rfbump.radio.link_budget import rx_power_dbm
from rfbump.units import kmh_to_mps

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]
Int8Array = npt.NDArray[np.int8]


class IvuMode(enum.IntEnum):
    """States of the operation protocol (codes in :attr:`Commands.state`)."""

    LISTENING = 0
    DECODING = 1
    ACQUIRING = 2
    DEPARTING = 3
    RANGING = 4
    ARMED = 5
    BRAKING = 6
    ZONE = 7
    RELEASING = 8
    RELEASED = 9
    IGNORING = 10
    EXEMPT = 11


_M = IvuMode
#: RSUs a vehicle remembers having been released from (two close zones in a row).
SERVED_SLOTS = 2


def _paper_rssi_1m_dbm() -> float:
    return float(rx_power_dbm(1.0))


def _paper_pathloss() -> PathLossModel:
    return PathLossModel(rssi_1m_dbm=_paper_rssi_1m_dbm(), exponent=2.0)


@dataclass(frozen=True)
class IvuParams:
    """Parameters of the IVU controller (SI inside; defaults from the paper).

    Parameters
    ----------
    estimator
        Ranging estimator: ``"fit"`` (default, odometry-aided EKF with
        likelihood-ratio direction), ``"inversion"`` or ``"threshold"`` (the
        paper's).
    pathloss
        Path-loss model the estimators invert; default free space with the
        paper's Table II link budget (-48 dBm about 20 m from the RSU).
    fit
        Tuning of the ``fit`` estimator.
    secured
        Secured profile: frames that decode but fail verification are dropped
        and the (unauthenticated) fallback is disabled.
    fallback_enabled
        Use the paper's fallback when the payload never decodes.
    fir_order
        Order of the eq. (6) filter (paper: 2).
    acquisition_s
        RSSI acquisition before the direction decision [s] (paper: 10). With
        ``early_decision`` the decision may come sooner once confident.
    early_decision
        Leave acquisition early when the direction test is confident.
    min_samples
        Samples needed before any direction decision.
    reference_rssi_dbm
        The paper's trigger level (-48 dBm), used by ``threshold`` and as the
        fallback's proximity check.
    direction_llr
        Log-likelihood ratio needed to call a direction (``fit``) [-].
    trend_forgetting
        Forgetting factor of the FIR trend regression per sample (0, 1].
    k_sigma
        The braking point keeps the zone speed reachable even if the RSU is
        ``k_sigma`` standard deviations nearer than estimated.
    arm_sigma_m
        RANGING becomes ARMED once the RSU position is known to this [m].
    max_decel_mps2
        Largest deceleration ever commanded [m/s²] (paper: :math:`\\mu g`).
    plan_decel_mps2
        Deceleration the braking profile plans with [m/s²] (<= max).
    limiter_lag_s
        Allowance for the limiter's response delay in the braking point [s];
        the hard braking profile also leads by this much.
    zone_margin_m
        The hard braking profile reaches the zone speed this far before the
        zone's near bound [m] (the pass detector's peak fix errs late in its
        tail by a few metres; from the approach speed that is 12 km/h into the zone).
    release_limit_mps
        Limit outside zones, restored on release [m/s] (paper: 120 km/h).
    release_accel_mps2
        Rate at which the limit ramps back up on release [m/s²].
    max_zone_speed_mps, min_zone_speed_mps
        A payload's zone speed is clamped into this range [m/s] (paper: at most 12 km/h).
    fallback_zone_speed_mps, fallback_zone_length_m, fallback_zone_offset_m
        The fallback zone (paper: 6 km/h over 20 m; offset: the RSU's usual
        80 m before the bump).
    fallback_margin_db
        The fallback fires only once the filtered RSSI has come within this
        of the reference level [dB].
    lost_s
        A track before braking, or an ignored RSU, is dropped after this long
        without a frame [s].
    pass_drop_db
        The RSU counts as passed (its pole behind the vehicle) once the
        distance-smoothed RSSI has stayed this far below its maximum for
        ``pass_confirm_m`` [dB]. A limited episode is released only past the
        zone's end counted from there (and from the late bound of the
        estimate): a yagi beside the road peaks, and its RSSI falls, well
        before the pole, so neither the peak nor a falling RSSI alone marks it.
    pass_confirm_m
        ... for this much travel [m] (a fade recovers, a pass does not).
    pass_credit_m
        How far past the pole the pass detector fires at the least: the
        release point counts from the detection minus this [m]. Default: the
        detector's own delay (smoothing and confirmation, 2 x 15 m); a site's
        commissioning survey raises it to where the detector fires on the
        site's median RSSI, less 30 m.
    pass_smoothing_m
        Length of the pass detector's exponential smoother over distance [m]
        (longer than the peak detector's: bursts of blocked frames average out).
    near_drop_db
        Once that smoothed RSSI has fallen this far below its maximum, the
        maximum is taken for the RSU's peak: the RSU lies at the maximum's
        position corrected by the site's peak offset (``fit.peak_offset_m``)
        give or take ``fit.peak_sigma_m``, and the median and the near bound
        of the estimate are capped at 2 and ``-k_sigma`` sigmas of that (the
        near bound at least ``fit.peak_late_m`` before it) [dB].
        (The EKF alone reads the falling RSSI past a yagi's peak as an RSU
        still far ahead and drifts away with the vehicle.)
    near_hold_db
        While the smoothed RSSI is this far below its maximum (the vehicle at
        or past the RSSI's peak), the estimate of the RSU may only move closer,
        never recede with the vehicle [dB].
    near_window_m
        ... provided the estimate put the RSU within this distance ahead when
        that maximum was reached (a shadowing maximum far out is not the RSU's
        peak) [m].
    bound_window_m
        With two stages, the window of the first stage's bound by a maximum's
        zone (the limit no higher than the hard profile to the zone that
        maximum would start): it applies to a maximum that the estimate put
        within this distance ahead [m]. Wider than ``near_window_m``, which
        moves the estimate itself: the bound only slows the vehicle (session
        10's traces of the million sweep: the highway's two 30 km/h crossings
        had their last maximum 158-159 m before the estimate, and a crossing at
        24 km/h on two_rsus 174 m before it; the RSU was 80-125 m past that
        maximum).
    switch_margin_db
        Before braking, another served-direction RSU whose RSSI, smoothed over
        ``switch_smoothing_m``, is this much stronger than the tracked RSU's,
        smoothed the same way, starts a new track on it (of two RSUs in a row,
        the nearer one first) [dB].
    switch_smoothing_m
        The distance over which both RSSIs are smoothed for that comparison
        (exponential in odometer distance; longer than the pass detector's, so
        that shadowing of a few tens of metres does not flip the track) [m].
    switch_min_frames
        ... and only once that other RSU has been heard this many times since
        it was last out of earshot for ``lost_s``.
    switch_hold_m
        With ``two_stage``, the same switch is made in the first stage of
        braking (the limit at or above ``approach_speed_mps``, the tracked RSU
        not passed): the limit is then held where it was over this distance
        while the new track starts (an odometric hold) [m].
    served_memory_m
        An RSU whose zone this vehicle has been released from is ignored
        (its frames dropped) until it has not been heard for ``lost_s`` or the
        vehicle has driven this far [m] (no re-acquiring its back lobe).
    beacon_timeout_s
        A limited episode is released after this long without a beacon [s].
    max_limited_s
        No limited episode lasts longer than this [s]; the odometric hold
        over a zone left ahead of it lasts at most the time to cross the rest
        of that zone at the zone speed plus ``kernel.HOLD_SLACK_S`` longer.
    two_stage
        Brake in two stages (see the module docstring): first to
        ``approach_speed_mps`` on a wide bound of the zone's start, then to the
        zone speed on the usual bounds and the fixes near the RSU.
    approach_speed_mps
        The first stage's speed [m/s].
    approach_k_sigma
        The first stage plans against the zone starting this many standard
        deviations of the position estimate nearer than the median [-].
    approach_hold_m
        ... and reaches the approach speed this far before that wide bound [m]:
        the distance over which a late position estimate can still be put
        right from the approach speed. A zone that starts at least this far
        past its RSU cannot have begun before the vehicle has passed the RSU's
        RSSI peak: until then (frames still arriving, the smoothed RSSI within
        ``near_drop_db`` of its maximum) the limit may be the approach speed,
        rising back to it if an early estimate had put the zone speed in force.
    zone_lift_mps
        ... but no higher than this inside the estimate's zone once the
        direction test calls the RSU passed (the estimate's pole behind the
        vehicle, or its peak fixed) or departing [m/s]: a rising RSSI is then
        no proof that the pole is still ahead (session 10's traces of the
        million sweep: on the two-ray wet road the smoothed RSSI reached new
        maxima up to 46 m past the pole and a truck allowed the approach speed
        met the zone at 19 km/h when it fell 12 m before it; on the highway a
        motorcycle met it at 14 km/h).
        At or below the zone's 12 km/h bound, such a lift cannot carry a
        vehicle over it.
    approach_frame_gap_s
        ... provided a frame of the RSU arrived within this time [s] (without
        frames the RSSI cannot say where the vehicle is).
    approach_sigma_m
        The first stage starts on a confident approach call once the position
        estimate's standard deviation is at most this [m], armed or not: a
        vehicle whose estimate never narrows to ``arm_sigma_m`` before the
        pole (deep shadowing) slows to the approach speed on the wide bound
        instead of reaching the RSU at its free speed.
    """

    estimator: str = "fit"
    pathloss: PathLossModel = field(default_factory=_paper_pathloss)
    fit: FitParams = field(default_factory=FitParams)
    secured: bool = False
    fallback_enabled: bool = True
    fir_order: int = paper.FIR_ORDER
    acquisition_s: float = paper.RSSI_ACQUISITION_S
    early_decision: bool = True
    min_samples: int = 3
    reference_rssi_dbm: float = paper.REFERENCE_RSSI_DBM
    direction_llr: float = math.log(100.0)
    trend_forgetting: float = 1.0
    k_sigma: float = 2.0
    arm_sigma_m: float = 30.0
    max_decel_mps2: float = paper.MU * paper.G_MPS2
    plan_decel_mps2: float = 0.5 * paper.MU * paper.G_MPS2
    limiter_lag_s: float = 0.5
    zone_margin_m: float = 10.0
    release_limit_mps: float = kmh_to_mps(paper.MAX_SPEED_KMH)
    release_accel_mps2: float = 2.0
    max_zone_speed_mps: float = kmh_to_mps(paper.BUMP_SPEED_MAX_KMH)
    min_zone_speed_mps: float = kmh_to_mps(1.0)
    fallback_zone_speed_mps: float = kmh_to_mps(paper.FALLBACK_ZONE_SPEED_KMH)
    fallback_zone_length_m: float = paper.FALLBACK_ZONE_LENGTH_M
    fallback_zone_offset_m: float = paper.RSU_BEFORE_BUMP_M
    fallback_margin_db: float = 6.0
    lost_s: float = 5.0
    pass_drop_db: float = 20.0
    pass_confirm_m: float = 15.0
    pass_smoothing_m: float = 15.0
    pass_credit_m: float = 30.0
    near_drop_db: float = 8.0
    near_window_m: float = 150.0
    bound_window_m: float = 200.0
    near_hold_db: float = 3.0
    served_memory_m: float = 2000.0
    switch_margin_db: float = 3.0
    switch_smoothing_m: float = 50.0
    switch_min_frames: int = 10
    switch_hold_m: float = 400.0
    beacon_timeout_s: float = 60.0
    max_limited_s: float = 300.0
    two_stage: bool = True
    approach_speed_mps: float = kmh_to_mps(30.0)
    approach_k_sigma: float = 3.0
    approach_hold_m: float = 80.0
    zone_lift_mps: float = kmh_to_mps(12.0)
    approach_frame_gap_s: float = 0.5
    approach_sigma_m: float = 150.0

    def __post_init__(self) -> None:
        if self.estimator not in ESTIMATOR_NAMES:
            raise ParameterError("estimator", self.estimator, " | ".join(ESTIMATOR_NAMES))
        if not isinstance(self.pathloss, PathLossModel):
            raise ParameterError("pathloss", self.pathloss, "a PathLossModel")
        if not isinstance(self.fit, FitParams):
            raise ParameterError("fit", self.fit, "a FitParams")
        if not isinstance(self.fir_order, int) or not 0 <= self.fir_order <= 64:
            raise ParameterError("fir_order", self.fir_order, "an integer in [0, 64]")
        if not isinstance(self.min_samples, int) or not 1 <= self.min_samples <= 1000:
            raise ParameterError("min_samples", self.min_samples, "an integer in [1, 1000]")
        ranges: dict[str, tuple[float, float]] = {
            "acquisition_s": (0.0, 600.0),
            "reference_rssi_dbm": (-150.0, 30.0),
            "direction_llr": (0.0, 1e6),
            "trend_forgetting": (1e-3, 1.0),
            "k_sigma": (0.0, 10.0),
            "arm_sigma_m": (0.0, 1e6),
            "max_decel_mps2": (0.1, 15.0),
            "plan_decel_mps2": (0.1, 15.0),
            "limiter_lag_s": (0.0, 10.0),
            "zone_margin_m": (0.0, 1000.0),
            "release_limit_mps": (1.0, 100.0),
            "release_accel_mps2": (0.1, 20.0),
            "max_zone_speed_mps": (0.1, 100.0),
            "min_zone_speed_mps": (0.1, 100.0),
            "fallback_zone_speed_mps": (0.1, 100.0),
            "fallback_zone_length_m": (0.0, 10000.0),
            "fallback_zone_offset_m": (0.0, 10000.0),
            "fallback_margin_db": (0.0, 100.0),
            "lost_s": (0.0, 3600.0),
            "pass_drop_db": (1.0, 100.0),
            "pass_confirm_m": (0.0, 1000.0),
            "pass_smoothing_m": (0.1, 1000.0),
            "pass_credit_m": (0.0, 1000.0),
            "near_drop_db": (0.5, 100.0),
            "near_window_m": (1.0, 10000.0),
            "bound_window_m": (0.0, 10000.0),
            "near_hold_db": (0.0, 100.0),
            "served_memory_m": (0.0, 1e6),
            "switch_margin_db": (0.0, 100.0),
            "switch_smoothing_m": (0.1, 10000.0),
            "switch_min_frames": (1, 100000),
            "switch_hold_m": (0.0, 10000.0),
            "beacon_timeout_s": (0.0, 3600.0),
            "max_limited_s": (1.0, 86400.0),
            "approach_speed_mps": (0.1, 100.0),
            "approach_k_sigma": (0.0, 10.0),
            "approach_hold_m": (0.0, 10000.0),
            "zone_lift_mps": (0.0, 100.0),
            "approach_frame_gap_s": (0.0, 60.0),
            "approach_sigma_m": (0.0, 1e6),
        }
        for f in fields(self):
            if f.name in ranges:
                lo, hi = ranges[f.name]
                value = getattr(self, f.name)
                ok = isinstance(value, int | float) and math.isfinite(value) and lo <= value <= hi
                if not ok or isinstance(value, bool):
                    raise ParameterError(f.name, value, f"a finite number in [{lo:g}, {hi:g}]")
        if self.plan_decel_mps2 > self.max_decel_mps2:
            raise ParameterError(
                "plan_decel_mps2",
                self.plan_decel_mps2,
                f"<= max_decel_mps2 ({self.max_decel_mps2})",
            )
        if not isinstance(self.two_stage, bool):
            raise ParameterError("two_stage", self.two_stage, "true or false")
        if self.min_zone_speed_mps > self.max_zone_speed_mps:
            raise ParameterError(
                "min_zone_speed_mps",
                self.min_zone_speed_mps,
                f"<= max_zone_speed_mps ({self.max_zone_speed_mps})",
            )
        if self.fallback_zone_speed_mps > self.max_zone_speed_mps:
            raise ParameterError(
                "fallback_zone_speed_mps",
                self.fallback_zone_speed_mps,
                f"<= max_zone_speed_mps ({self.max_zone_speed_mps})",
            )

    @property
    def reference_distance_m(self) -> float:
        """Along-road distance at which the model reaches the reference RSSI [m]."""
        d = self.pathloss.distance_m(self.reference_rssi_dbm)
        return float(self.pathloss.along_road_m(d))


@dataclass
class IvuState:
    """Per-vehicle controller state, structure of arrays (shapes ``(n,)``)."""

    mode: Int8Array
    rsu_id: IntArray
    last_time_s: FloatArray
    last_frame_s: FloatArray
    track_start_s: FloatArray
    limited_since_s: FloatArray
    limit_mps: FloatArray
    fallback: BoolArray
    have_payload: BoolArray
    zone_speed_mps: FloatArray
    zone_length_m: FloatArray
    zone_offset_m: FloatArray
    rsu_pos_m: FloatArray
    rsu_sigma_m: FloatArray
    rsu_low_m: FloatArray
    rsu_high_m: FloatArray
    frozen: BoolArray
    samples: IntArray
    pass_smooth_dbm: FloatArray
    pass_last_m: FloatArray
    pass_max_dbm: FloatArray
    pass_lag_m: FloatArray
    pass_max_s_m: FloatArray
    pass_max_ahead_m: FloatArray
    pass_low_dbm: FloatArray  # lowest smoothed RSSI since its maximum [dBm]
    cap_undone_m: FloatArray  # where the maximum of an undone cap was (NaN: none) [m]
    approached_id: IntArray  # RSU whose approach call a switch ended (-1: none)
    approached_m: FloatArray  # odometer at that switch [m]
    near_cap_m: FloatArray
    pass_cand_m: FloatArray
    passed_m: FloatArray
    hold_end_m: FloatArray  # odometric zone hold handed over from a passed RSU [m]
    hold_speed_mps: FloatArray
    hold_lim_mps: FloatArray  # its own limit, NaN when no hold
    hold_since_s: FloatArray
    served_ids: IntArray  # (SERVED_SLOTS, n): RSUs released from, -1 free
    served_odo_m: FloatArray  # (SERVED_SLOTS, n): odometer at release [m]
    served_heard_s: FloatArray  # (SERVED_SLOTS, n): last frame heard from it [s]
    served_pass: FloatArray  # (kernel.SERVED_ROWS, SERVED_SLOTS, n): its maximum, smoother
    alt_rsu_id: IntArray  # another served-direction RSU heard while tracking, -1 none
    alt: FloatArray  # (ALT_ROWS, n): kernel.A_* rows, the switch comparison's smoothers
    trend: FloatArray  # (5, n): weighted sums w, t, f, tt, tf
    fir: FirBank
    bank: RangeBank

    @property
    def n(self) -> int:
        """Number of vehicles."""
        return int(self.mode.shape[0])


def init_state(n: int, params: IvuParams | None = None) -> IvuState:
    """Allocate the state of ``n`` vehicles, all LISTENING with the release limit."""
    if not isinstance(n, int) or isinstance(n, bool) or n < 0:
        raise ParameterError("n", n, "a non-negative integer")
    p = params or IvuParams()
    return IvuState(
        mode=np.full(n, _M.LISTENING, dtype=np.int8),
        rsu_id=np.full(n, -1, dtype=np.int64),
        last_time_s=np.full(n, np.nan),
        last_frame_s=np.full(n, -np.inf),
        track_start_s=np.zeros(n),
        limited_since_s=np.zeros(n),
        limit_mps=np.full(n, p.release_limit_mps),
        fallback=np.zeros(n, dtype=np.bool_),
        have_payload=np.zeros(n, dtype=np.bool_),
        zone_speed_mps=np.full(n, p.fallback_zone_speed_mps),
        zone_length_m=np.full(n, p.fallback_zone_length_m),
        zone_offset_m=np.full(n, p.fallback_zone_offset_m),
        rsu_pos_m=np.full(n, np.nan),
        rsu_sigma_m=np.full(n, np.nan),
        rsu_low_m=np.full(n, np.nan),
        rsu_high_m=np.full(n, np.nan),
        frozen=np.zeros(n, dtype=np.bool_),
        samples=np.zeros(n, dtype=np.int64),
        pass_smooth_dbm=np.full(n, np.nan),
        pass_last_m=np.zeros(n),
        pass_max_dbm=np.full(n, -np.inf),
        pass_lag_m=np.zeros(n),
        pass_max_s_m=np.full(n, np.nan),
        pass_max_ahead_m=np.full(n, np.inf),
        pass_low_dbm=np.full(n, np.inf),
        cap_undone_m=np.full(n, np.nan),
        approached_id=np.full(n, -1, dtype=np.int64),
        approached_m=np.full(n, np.nan),
        near_cap_m=np.full(n, np.nan),
        pass_cand_m=np.full(n, np.nan),
        passed_m=np.full(n, np.nan),
        hold_end_m=np.full(n, np.nan),
        hold_speed_mps=np.full(n, np.nan),
        hold_lim_mps=np.full(n, np.nan),
        hold_since_s=np.zeros(n),
        served_ids=np.full((SERVED_SLOTS, n), -1, dtype=np.int64),
        served_odo_m=np.zeros((SERVED_SLOTS, n)),
        served_heard_s=np.zeros((SERVED_SLOTS, n)),
        served_pass=kernel.served_pass_init(SERVED_SLOTS, n),
        alt_rsu_id=np.full(n, -1, dtype=np.int64),
        alt=kernel.alt_init(n),
        trend=np.zeros((5, n)),
        fir=FirBank.empty(n, p.fir_order),
        bank=RangeBank.empty(n, p.fit),
    )


def same_layout(a: Any, b: Any) -> bool:
    """Whether two states have the same fields, array shapes and dtypes.

    A state saved by another version of the controller (one with other fields,
    or more rows in ``alt``) must not reach the compiled kernel, which does not
    check bounds.
    """
    if type(a) is not type(b) or not is_dataclass(a):
        return False
    for f in fields(a):
        if not (hasattr(a, f.name) and hasattr(b, f.name)):
            return False
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if isinstance(vb, np.ndarray):
            if not (isinstance(va, np.ndarray) and va.shape == vb.shape and va.dtype == vb.dtype):
                return False
        elif is_dataclass(vb):
            if not same_layout(va, vb):
                return False
        elif type(va) is not type(vb):
            return False
    return True


def _arr(x: npt.ArrayLike, n: int, dtype: type, name: str) -> npt.NDArray[np.generic]:
    a: npt.NDArray[np.generic] = np.asarray(x, dtype=dtype)
    if a.ndim == 0:
        a = np.full(n, a, dtype=dtype)
    if a.shape != (n,):
        raise ParameterError(name, a.shape, f"shape ({n},)")
    return a


@dataclass
class TickInputs:
    """What the IVU learns in one tick, one row per vehicle (shapes ``(n,)``).

    Scalars are broadcast. Payload fields are read only where ``decoded``.
    """

    time_s: FloatArray
    speed_mps: FloatArray
    odometer_m: FloatArray
    frame_received: BoolArray
    rssi_dbm: FloatArray
    zone_speed_kmh: FloatArray
    zone_length_m: FloatArray
    zone_offset_m: FloatArray
    rsu_id: IntArray
    decoded: BoolArray
    verified: BoolArray
    served_direction: BoolArray
    exempt: BoolArray
    # A second decoded, verified frame of the same tick from another RSU of the
    # served direction (a receiver hears every RSU in range): its RSSI (NaN:
    # none), RSU and payload. Optional; None means none in any row.
    rssi2_dbm: FloatArray | None = None
    rsu2_id: IntArray | None = None
    zone_speed2_kmh: FloatArray | None = None
    zone_length2_m: FloatArray | None = None
    zone_offset2_m: FloatArray | None = None

    def __post_init__(self) -> None:
        n = np.shape(self.time_s)[0] if np.ndim(self.time_s) == 1 else 1
        if self.rssi2_dbm is None:
            self.rssi2_dbm = np.full(n, np.nan)
        if self.rsu2_id is None:
            self.rsu2_id = np.full(n, -1, dtype=np.int64)
        for name in ("zone_speed2_kmh", "zone_length2_m", "zone_offset2_m"):
            if getattr(self, name) is None:
                setattr(self, name, np.full(n, np.nan))

    @classmethod
    def make(
        cls,
        n: int,
        *,
        time_s: npt.ArrayLike,
        speed_mps: npt.ArrayLike,
        odometer_m: npt.ArrayLike,
        frame_received: npt.ArrayLike = False,
        rssi_dbm: npt.ArrayLike = np.nan,
        zone_speed_kmh: npt.ArrayLike = paper.BUMP_SPEED_KMH,
        zone_length_m: npt.ArrayLike = paper.ZONE_LENGTH_M,
        zone_offset_m: npt.ArrayLike = paper.RSU_BEFORE_BUMP_M,
        rsu_id: npt.ArrayLike = 0,
        decoded: npt.ArrayLike = True,
        verified: npt.ArrayLike = True,
        served_direction: npt.ArrayLike = True,
        exempt: npt.ArrayLike = False,
        rssi2_dbm: npt.ArrayLike = np.nan,
        rsu2_id: npt.ArrayLike = -1,
        zone_speed2_kmh: npt.ArrayLike = np.nan,
        zone_length2_m: npt.ArrayLike = np.nan,
        zone_offset2_m: npt.ArrayLike = np.nan,
    ) -> TickInputs:
        """Build inputs for ``n`` vehicles, broadcasting scalars, checking shapes."""
        f, b, i = np.float64, np.bool_, np.int64
        return cls(
            time_s=_arr(time_s, n, f, "time_s"),  # type: ignore[arg-type]
            speed_mps=_arr(speed_mps, n, f, "speed_mps"),  # type: ignore[arg-type]
            odometer_m=_arr(odometer_m, n, f, "odometer_m"),  # type: ignore[arg-type]
            frame_received=_arr(frame_received, n, b, "frame_received"),  # type: ignore[arg-type]
            rssi_dbm=_arr(rssi_dbm, n, f, "rssi_dbm"),  # type: ignore[arg-type]
            zone_speed_kmh=_arr(zone_speed_kmh, n, f, "zone_speed_kmh"),  # type: ignore[arg-type]
            zone_length_m=_arr(zone_length_m, n, f, "zone_length_m"),  # type: ignore[arg-type]
            zone_offset_m=_arr(zone_offset_m, n, f, "zone_offset_m"),  # type: ignore[arg-type]
            rsu_id=_arr(rsu_id, n, i, "rsu_id"),  # type: ignore[arg-type]
            decoded=_arr(decoded, n, b, "decoded"),  # type: ignore[arg-type]
            verified=_arr(verified, n, b, "verified"),  # type: ignore[arg-type]
            served_direction=_arr(served_direction, n, b, "served_direction"),  # type: ignore[arg-type]
            exempt=_arr(exempt, n, b, "exempt"),  # type: ignore[arg-type]
            rssi2_dbm=_arr(rssi2_dbm, n, f, "rssi2_dbm"),  # type: ignore[arg-type]
            rsu2_id=_arr(rsu2_id, n, i, "rsu2_id"),  # type: ignore[arg-type]
            zone_speed2_kmh=_arr(zone_speed2_kmh, n, f, "zone_speed2_kmh"),  # type: ignore[arg-type]
            zone_length2_m=_arr(zone_length2_m, n, f, "zone_length2_m"),  # type: ignore[arg-type]
            zone_offset2_m=_arr(zone_offset2_m, n, f, "zone_offset2_m"),  # type: ignore[arg-type]
        )

    @classmethod
    def quiet(
        cls, n: int, *, time_s: npt.ArrayLike, speed_mps: npt.ArrayLike, odometer_m: npt.ArrayLike
    ) -> TickInputs:
        """A tick in which no vehicle received a frame."""
        return cls.make(n, time_s=time_s, speed_mps=speed_mps, odometer_m=odometer_m)

    def check(self, n: int) -> None:
        """Raise :class:`ParameterError` if a field is not an array of shape ``(n,)``."""
        for name in _TICK_FIELDS:
            a = getattr(self, name)
            if not isinstance(a, np.ndarray) or a.shape != (n,):
                raise ParameterError(
                    name, getattr(a, "shape", type(a)), f"an array of shape ({n},)"
                )


_TICK_FIELDS = tuple(f.name for f in fields(TickInputs))


@dataclass
class Commands:
    """What the controller outputs in one tick (fresh arrays, shapes ``(n,)``)."""

    limit_mps: FloatArray
    state: Int8Array
    prev_state: Int8Array
    changed: BoolArray
    entered: npt.NDArray[np.int32]
    distance_estimate_m: FloatArray
    distance_sigma_m: FloatArray
    direction: Int8Array
    fallback: BoolArray
    rsu_id: IntArray


class Transition(NamedTuple):
    """One logged state change: vehicle row, from, to, and modes passed through."""

    vehicle: int
    from_mode: IvuMode
    to_mode: IvuMode
    via: tuple[IvuMode, ...]


def transitions(commands: Commands) -> list[Transition]:
    """The state changes of one tick, for logs (one record per vehicle that changed)."""
    out: list[Transition] = []
    for i in np.flatnonzero(commands.changed | (commands.entered != 0)):
        bits = int(commands.entered[i])
        to = IvuMode(int(commands.state[i]))
        via = tuple(m for m in IvuMode if bits >> int(m) & 1 and m != to)
        out.append(Transition(int(i), IvuMode(int(commands.prev_state[i])), to, via))
    return out


_PACKED: dict[int, tuple[IvuParams, FloatArray]] = {}


def _packed(params: IvuParams) -> FloatArray:
    """The kernel's parameter vector for ``params``, packed once per parameter object.

    Keyed by identity (the object is kept, so its id is not reused): hashing a
    frozen dataclass of some 60 fields on every call would cost more than a
    tick of a small batch.
    """
    hit = _PACKED.get(id(params))
    if hit is not None and hit[0] is params:
        return hit[1]
    out = kernel.pack(params)
    out.setflags(write=False)
    if len(_PACKED) >= 64:
        _PACKED.clear()
    _PACKED[id(params)] = (params, out)
    return out


def warm_up(params: IvuParams | None = None) -> None:
    """Compile the kernel now (or load it from Numba's on-disk cache).

    The first :func:`step` in a process otherwise pays for it: some 15-25 s of
    compilation on this 2-core machine the first time the code runs anywhere,
    under a second once cached. Real-time callers (the IVU agent, the HIL rig)
    call this before their clock starts. Works on a one-vehicle state, the
    layout the runtime uses; the result is discarded.
    """
    p = params or IvuParams()
    step(init_state(1, p), TickInputs.quiet(1, time_s=0.0, speed_mps=0.0, odometer_m=0.0), p)


def _kernel_args(
    st: IvuState,
    inputs: TickInputs,
    params: IvuParams,
    outputs: tuple[npt.NDArray[np.generic], ...],
) -> tuple[Any, ...]:
    """The argument list of :func:`rfbump.ivu.kernel.step_rows` (``outputs``: its last five)."""
    fir, bank = st.fir, st.bank
    return (
        inputs.time_s, inputs.speed_mps, inputs.odometer_m, inputs.frame_received,
        inputs.rssi_dbm, inputs.zone_speed_kmh, inputs.zone_length_m, inputs.zone_offset_m,
        inputs.rsu_id, inputs.decoded, inputs.verified, inputs.served_direction, inputs.exempt,
        inputs.rssi2_dbm, inputs.rsu2_id, inputs.zone_speed2_kmh, inputs.zone_length2_m,
        inputs.zone_offset2_m,
        st.mode, st.rsu_id, st.last_time_s, st.last_frame_s, st.track_start_s,
        st.limited_since_s, st.limit_mps, st.fallback, st.have_payload, st.zone_speed_mps,
        st.zone_length_m, st.zone_offset_m, st.rsu_pos_m, st.rsu_sigma_m, st.rsu_low_m,
        st.rsu_high_m, st.frozen, st.samples, st.pass_smooth_dbm, st.pass_last_m,
        st.pass_max_dbm, st.pass_lag_m, st.pass_max_s_m, st.pass_max_ahead_m, st.pass_low_dbm,
        st.cap_undone_m, st.approached_id, st.approached_m, st.near_cap_m,
        st.pass_cand_m, st.passed_m, st.hold_end_m, st.hold_speed_mps, st.hold_lim_mps,
        st.hold_since_s, st.served_ids, st.served_odo_m, st.served_heard_s, st.served_pass,
        st.alt_rsu_id,
        st.alt, st.trend,
        fir.buffer, fir.count, fir.head,
        bank.x, bank.p, bank.s0_m, bank.last_s_m, bank.llr, bank.samples, bank.peak_rssi_dbm,
        bank.peak_s_m, bank.peak_fixed, bank.smooth_dbm, bank.cand_s_m, bank.peak_rise_db,
        bank.smooth_lag_m, bank.ring_s_m, bank.ring_dbm, bank.ring_head, bank.ring_last_s_m,
        float(bank.position_floor_m),
        _packed(params),
        *outputs,
    )  # fmt: skip


def step(state: IvuState, inputs: TickInputs, params: IvuParams) -> tuple[IvuState, Commands]:
    """Advance every vehicle by one tick of the operation protocol.

    Parameters
    ----------
    state
        From :func:`init_state`; updated in place and returned.
    inputs
        This tick's inputs, arrays of shape ``(n,)``.
    params
        Controller parameters (the same object for every tick of a run).

    Returns
    -------
    (IvuState, Commands)
        The state (same object) and this tick's commands.
    """
    n = state.n
    inputs.check(n)
    st = state
    prev = np.empty(n, dtype=np.int8)
    entered = np.empty(n, dtype=np.int32)
    dist = np.empty(n)
    sigma = np.empty(n)
    direction = np.empty(n, dtype=np.int8)
    kernel.step_rows(*_kernel_args(st, inputs, params, (prev, entered, dist, sigma, direction)))
    return st, Commands(
        limit_mps=st.limit_mps.copy(),
        state=st.mode.copy(),
        prev_state=prev,
        changed=st.mode != prev,
        entered=entered,
        distance_estimate_m=dist,
        distance_sigma_m=sigma,
        direction=direction,
        fallback=st.fallback.copy(),
        rsu_id=st.rsu_id.copy(),
    )


class BoundStep:
    """:func:`step` bound to one state, one set of input buffers and one parameter object.

    For a caller that steps the same rows every tick and refills the same input
    arrays in place (the SUMO co-simulation): each call runs the compiled
    kernel on the bound arrays, with none of :func:`step`'s per-call work
    (shape checks, the kernel's argument list of some 75 arrays, fresh output
    arrays and :class:`Commands`). The results are :func:`step`'s, exactly: the
    state is updated in place (``state.limit_mps`` and ``state.mode`` are the
    commands' ``limit_mps`` and ``state``), and the other outputs of the last
    tick are in ``prev_state``, ``entered``, ``distance_estimate_m``,
    ``distance_sigma_m`` and ``direction`` (overwritten by the next call: copy
    them to keep them).

    Valid while the state's and the inputs' arrays are the objects it was bound
    to: bind again after replacing any of them (e.g. a pool that grows).
    """

    def __init__(self, state: IvuState, inputs: TickInputs, params: IvuParams) -> None:
        n = state.n
        inputs.check(n)
        self.state = state
        self.inputs = inputs
        self.params = params
        self.prev_state: Int8Array = np.empty(n, dtype=np.int8)
        self.entered: npt.NDArray[np.int32] = np.empty(n, dtype=np.int32)
        self.distance_estimate_m: FloatArray = np.empty(n)
        self.distance_sigma_m: FloatArray = np.empty(n)
        self.direction: Int8Array = np.empty(n, dtype=np.int8)
        outputs = (
            self.prev_state,
            self.entered,
            self.distance_estimate_m,
            self.distance_sigma_m,
            self.direction,
        )
        self._args = _kernel_args(state, inputs, params, outputs)
        self._kernel = kernel.step_rows

    def __call__(self) -> None:
        """Advance every bound row by one tick (the inputs as they are now)."""
        self._kernel(*self._args)
