"""The IVU's operation protocol as an explicit state machine over arrays.

One call, :func:`step`, advances every vehicle of a batch by one tick. The
simulator, the SUMO co-simulation and the runtime daemon all call it; a batch
of one and a batch of a million take the same code path (NumPy array
operations only, no Python loop over vehicles, O(1) work and memory per
vehicle per tick).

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
and ``exempt`` (emergency class). :meth:`TickInputs.quiet` builds a tick with
no frame.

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
2. while braking toward a zone the limit never rises;
3. a zone is left after its length by odometry, and any limited episode ends
   after ``beacon_timeout_s`` without a beacon and after ``max_limited_s`` in
   any case;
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

Near the RSU and after it (issue 5: a yagi beside the road peaks 19-35 m
*before* its pole, so neither its RSSI peak nor a falling RSSI marks the pole):

- the RSSI smoothed over distance (``pass_smoothing_m``) is watched for its
  maximum; once it has fallen ``near_drop_db`` below it, the RSU is placed at
  the maximum corrected by the site's peak offset (``fit.peak_offset_m``) and
  the estimate is capped there; at or past the maximum (``near_hold_db``
  below it) the estimate may only move closer, never recede with the vehicle;
- once braking or ARMED with a served-direction payload, a falling RSSI is no
  departure; the episode ends only by odometry past the zone's end counted
  from the point where the RSU was passed (the smoothed RSSI ``pass_drop_db``
  below its maximum for ``pass_confirm_m``, less ``pass_credit_m``) and from
  the estimate's late bound, or by the timeouts of rule 3;
- in the zone with the RSU passed, the rest of the episode is an odometric
  hold (RELEASING, the limit held at the zone speed to that point) and the
  tracker is free for the next RSU; an RSU released from is remembered
  (``served_memory_m``) and its frames are dropped;
- before braking, a served-direction frame ``switch_margin_db`` stronger than
  the tracked RSU's starts a track on that (nearer) RSU.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, fields
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from rfbump import paper
from rfbump.errors import ParameterError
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


def _table(*modes: IvuMode) -> BoolArray:
    """A boolean lookup table indexed by mode code: ``table[mode]`` is membership.

    Built once at import; indexing costs one gather per call, where
    ``numpy.isin`` sorts and searches every time (about 2 ms a tick at n = 1).
    """
    table = np.zeros(len(IvuMode), dtype=np.bool_)
    table[[int(m) for m in modes]] = True
    return table


_TRACKING = _table(
    _M.DECODING, _M.ACQUIRING, _M.DEPARTING, _M.RANGING, _M.ARMED, _M.BRAKING, _M.ZONE
)
_PRE_BRAKE = _table(_M.DECODING, _M.ACQUIRING, _M.RANGING, _M.ARMED)
_IGNORE = _table(_M.DEPARTING, _M.RELEASED, _M.IGNORING)  # left when out of range
_LIMITED = _table(_M.BRAKING, _M.ZONE, _M.RELEASING)
# A frame of another RSU starts a new track from these (RELEASING: the zone
# just served is behind; the next one may be close, two_rsus has 250 m).
_SWITCHABLE = _table(_M.DEPARTING, _M.RELEASED, _M.IGNORING, _M.RELEASING)
_HOLDING = _table(_M.BRAKING, _M.ZONE)
_RANGED = _table(_M.RANGING, _M.ARMED)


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
        Allowance for the limiter's response delay in the braking point [s].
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
        of the estimate are capped at 2 and ``-k_sigma`` sigmas of that [dB].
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
    switch_margin_db
        Before braking, a served-direction frame of another RSU this much
        stronger than the tracked RSU's smoothed RSSI starts a new track on it
        (of two RSUs in a row, the nearer one first) [dB].
    served_memory_m
        An RSU whose zone this vehicle has been released from is ignored
        (its frames dropped) until it has not been heard for ``lost_s`` or the
        vehicle has driven this far [m] (no re-acquiring its back lobe).
    beacon_timeout_s
        A limited episode is released after this long without a beacon [s].
    max_limited_s
        No limited episode lasts longer than this [s].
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
    near_hold_db: float = 3.0
    served_memory_m: float = 2000.0
    switch_margin_db: float = 6.0
    beacon_timeout_s: float = 60.0
    max_limited_s: float = 300.0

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
            "near_hold_db": (0.0, 100.0),
            "served_memory_m": (0.0, 1e6),
            "switch_margin_db": (0.0, 100.0),
            "beacon_timeout_s": (0.0, 3600.0),
            "max_limited_s": (1.0, 86400.0),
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
        trend=np.zeros((5, n)),
        fir=FirBank.empty(n, p.fir_order),
        bank=RangeBank.empty(n, p.fit),
    )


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
        )

    @classmethod
    def quiet(
        cls, n: int, *, time_s: npt.ArrayLike, speed_mps: npt.ArrayLike, odometer_m: npt.ArrayLike
    ) -> TickInputs:
        """A tick in which no vehicle received a frame."""
        return cls.make(n, time_s=time_s, speed_mps=speed_mps, odometer_m=odometer_m)

    def check(self, n: int) -> None:
        """Raise :class:`ParameterError` if a field is not an array of shape ``(n,)``."""
        for f in fields(self):
            a = getattr(self, f.name)
            if not isinstance(a, np.ndarray) or a.shape != (n,):
                raise ParameterError(
                    f.name, getattr(a, "shape", type(a)), f"an array of shape ({n},)"
                )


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


def _isin(mode: Int8Array, table: BoolArray) -> BoolArray:
    """Membership of each vehicle's mode in a group built by :func:`_table`."""
    return np.asarray(table[mode])


class _Tick:
    """Mutable helpers for one call of :func:`step` (mode changes with logging)."""

    def __init__(self, state: IvuState) -> None:
        self.state = state
        self.entered = np.zeros(state.n, dtype=np.int32)

    def go(self, mask: BoolArray, mode: IvuMode) -> None:
        if mask.any():
            self.state.mode[mask] = mode
            self.entered[mask] |= np.int32(1 << int(mode))


def _profile(togo_m: FloatArray, vz_mps: FloatArray, decel_mps2: float) -> FloatArray:
    """Speed allowed ``togo_m`` before the zone, eq. (2): :math:`\\sqrt{v_z^2 + 2 a x}`.

    Unknown distances (NaN) allow only the zone speed.
    """
    x = np.where(np.isfinite(togo_m), np.maximum(togo_m, 0.0), 0.0)
    return np.asarray(np.sqrt(vz_mps * vz_mps + 2.0 * decel_mps2 * x))


def _brake_now(
    pos_m: FloatArray,
    low_m: FloatArray,
    offset_m: FloatArray,
    vz_mps: FloatArray,
    s_m: FloatArray,
    v_mps: FloatArray,
    p: IvuParams,
) -> BoolArray:
    """Whether the braking point is reached (see the module docstring)."""
    excess = np.maximum(v_mps * v_mps - vz_mps * vz_mps, 0.0)
    lag = v_mps * p.limiter_lag_s
    need_plan = excess / (2.0 * p.plan_decel_mps2) + lag
    need_max = excess / (2.0 * p.max_decel_mps2) + lag
    mid_left = pos_m + offset_m - s_m
    low_left = low_m + offset_m - s_m
    ok = np.isfinite(mid_left) & np.isfinite(low_left)
    return np.asarray(ok & ((mid_left <= need_plan) | (low_left <= need_max)))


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
    p = params
    st = state
    tk = _Tick(st)
    prev = st.mode.copy()
    t = inputs.time_s
    s = inputs.odometer_m
    v = np.maximum(inputs.speed_mps, 0.0)
    dt = np.where(np.isfinite(st.last_time_s), np.maximum(t - st.last_time_s, 0.0), 0.0)
    st.last_time_s[:] = t
    release = p.release_limit_mps

    # --- which frames count -------------------------------------------------
    heard = inputs.frame_received & np.isfinite(inputs.rssi_dbm)
    if p.secured:
        heard &= ~(inputs.decoded & ~inputs.verified)
    # RSUs this vehicle was released from: forget them once unheard for
    # ``lost_s`` or far behind, else drop their frames (no re-acquiring).
    sid = st.served_ids
    forget = (sid >= 0) & (
        (t[None, :] - st.served_heard_s > p.lost_s)
        | (s[None, :] - st.served_odo_m > p.served_memory_m)
    )
    sid[forget] = -1
    mine = (sid >= 0) & (sid == inputs.rsu_id[None, :]) & (heard & inputs.decoded)[None, :]
    st.served_heard_s[mine] = np.broadcast_to(t, mine.shape)[mine]
    heard &= ~mine.any(axis=0)
    pay = heard & inputs.decoded
    other = pay & (st.rsu_id >= 0) & (inputs.rsu_id != st.rsu_id)
    switch = other & _isin(st.mode, _SWITCHABLE)
    nearer = other & inputs.served_direction & _isin(st.mode, _PRE_BRAKE)
    nearer &= inputs.rssi_dbm > st.pass_smooth_dbm + p.switch_margin_db
    switch |= nearer
    tk.go(switch, _M.LISTENING)
    heard &= ~(other & ~switch)
    pay &= heard
    st.last_frame_s[heard] = t[heard]
    since_frame = t - st.last_frame_s

    # --- exempt vehicles are never limited ----------------------------------
    ex = inputs.exempt
    tk.go(ex & (st.mode != _M.EXEMPT), _M.EXEMPT)
    tk.go(~ex & (st.mode == _M.EXEMPT), _M.LISTENING)

    # --- losing an RSU before braking, or leaving an ignored one behind -------
    tk.go(_isin(st.mode, _IGNORE) & (since_frame > p.lost_s), _M.LISTENING)
    tk.go(_isin(st.mode, _PRE_BRAKE) & (since_frame > p.lost_s), _M.LISTENING)

    # --- a new track ----------------------------------------------------------
    start = heard & (st.mode == _M.LISTENING)
    if start.any():
        st.fir.reset(start)
        st.bank.reset(start)
        st.samples[start] = 0
        st.trend[:, start] = 0.0
        st.track_start_s[start] = t[start]
        st.rsu_id[start] = np.where(pay[start], inputs.rsu_id[start], -1)
        st.have_payload[start] = False
        st.fallback[start] = False
        st.frozen[start] = False
        st.rsu_pos_m[start] = np.nan
        st.limit_mps[start] = release
        st.rsu_sigma_m[start] = np.nan
        st.rsu_low_m[start] = np.nan
        st.rsu_high_m[start] = np.nan
        st.pass_max_dbm[start] = -np.inf
        st.pass_smooth_dbm[start] = np.nan
        st.pass_lag_m[start] = 0.0
        st.pass_max_s_m[start] = np.nan
        st.pass_max_ahead_m[start] = np.inf
        st.near_cap_m[start] = np.nan
        st.pass_cand_m[start] = np.nan
        st.passed_m[start] = np.nan
        tk.go(start, _M.DECODING)

    # --- samples of the tracked RSU -------------------------------------------
    proc = heard & _isin(st.mode, _TRACKING)
    taps = st.fir.taps
    pi = np.flatnonzero(proc)
    fir = st.fir.push(inputs.rssi_dbm, proc)
    st.samples[proc] += 1
    lam = p.trend_forgetting
    tr = st.trend
    if pi.size:
        tt = t[pi] - st.track_start_s[pi]
        ff = fir[pi]
        tr[:, pi] *= lam
        tr[0, pi] += 1.0
        tr[1, pi] += tt
        tr[2, pi] += ff
        tr[3, pi] += tt * tt
        tr[4, pi] += tt * ff
    # The bank runs for every estimator: its distance-smoothed RSSI also feeds
    # the pass detector below.
    st.bank.update(proc, s, inputs.rssi_dbm, p.pathloss, p.fit)
    if pi.size:
        # Pass detector: the smoothed RSSI stays ``pass_drop_db`` below its
        # maximum for ``pass_confirm_m`` (the odometer then marks a point past the pole).
        r_i = inputs.rssi_dbm[pi]
        prev_sm = st.pass_smooth_dbm[pi]
        step_m = np.abs(s[pi] - st.pass_last_m[pi])
        alpha = -np.expm1(-step_m / p.pass_smoothing_m)
        first = np.isnan(prev_sm)
        sm = np.where(first, r_i, prev_sm + alpha * (r_i - prev_sm))
        lag = np.where(first, 0.0, (1.0 - alpha) * (st.pass_lag_m[pi] + step_m))
        st.pass_smooth_dbm[pi] = sm
        st.pass_lag_m[pi] = lag
        st.pass_last_m[pi] = s[pi]
        higher = sm > st.pass_max_dbm[pi]
        mx = np.maximum(st.pass_max_dbm[pi], sm)
        st.pass_max_dbm[pi] = mx
        hi_i = pi[higher]
        st.pass_max_s_m[hi_i] = s[hi_i] - lag[higher]
        st.pass_max_ahead_m[hi_i] = np.where(
            np.isfinite(st.rsu_pos_m[hi_i]), st.rsu_pos_m[hi_i] - s[hi_i], np.inf
        )
        # A new maximum shows an earlier cap was a shadowing maximum: drop it
        # (not while limited: the braking target never recedes).
        unlimited = ~_isin(st.mode[hi_i], _HOLDING)
        st.near_cap_m[hi_i[unlimited]] = np.nan
        fell = (sm <= mx - p.near_drop_db) & (st.bank.samples[pi] >= p.min_samples)
        fell &= st.pass_max_ahead_m[pi] <= p.near_window_m
        # The cap is the peak's position (corrected by the site's peak offset);
        # the median and the near bound are capped at it and 2 sigma before it.
        cap = st.pass_max_s_m[pi] - p.fit.peak_offset_m
        st.near_cap_m[pi] = np.where(fell, np.fmin(st.near_cap_m[pi], cap), st.near_cap_m[pi])
        low_now = (sm <= mx - p.pass_drop_db) & (st.bank.samples[pi] >= p.min_samples)
        cand = st.pass_cand_m[pi]
        cand = np.where(low_now, np.where(np.isnan(cand), s[pi], cand), np.nan)
        st.pass_cand_m[pi] = cand
        done = low_now & (s[pi] - cand >= p.pass_confirm_m) & np.isnan(st.passed_m[pi])
        st.passed_m[pi[done]] = s[pi[done]]

    # --- payload ---------------------------------------------------------------
    pay_ok = (
        pay
        & np.isfinite(inputs.zone_speed_kmh)
        & np.isfinite(inputs.zone_length_m)
        & np.isfinite(inputs.zone_offset_m)
        & (inputs.zone_length_m >= 0.0)
        & (inputs.zone_offset_m >= 0.0)
    )
    pay_ok &= _isin(st.mode, _TRACKING)
    if pay_ok.any():
        zs = np.clip(
            kmh_to_mps(inputs.zone_speed_kmh[pay_ok]), p.min_zone_speed_mps, p.max_zone_speed_mps
        )
        st.zone_speed_mps[pay_ok] = zs
        st.zone_length_m[pay_ok] = inputs.zone_length_m[pay_ok]
        st.zone_offset_m[pay_ok] = inputs.zone_offset_m[pay_ok]
        st.rsu_id[pay_ok] = inputs.rsu_id[pay_ok]
        st.have_payload[pay_ok] = True
        st.fallback[pay_ok] = False
    unserved = pay_ok & ~inputs.served_direction
    tk.go(unserved & _isin(st.mode, _PRE_BRAKE), _M.IGNORING)
    tk.go(unserved & _isin(st.mode, _HOLDING), _M.RELEASING)
    tk.go(pay_ok & (st.mode == _M.DECODING), _M.ACQUIRING)

    # --- direction --------------------------------------------------------------
    # ``confident``: the test says approach; ``depart``: it says departure.
    # With a decoded payload for this carriageway the vehicle is taken to be
    # approaching unless the test says departure (a served-direction beacon is
    # heard before the zone; only a vehicle that started past it departs).
    if p.estimator == "fit":
        llr = st.bank.llr
        confident = llr > p.direction_llr
        depart = llr < -p.direction_llr
        direction = st.bank.direction(p.direction_llr)
    else:
        w, ts, fs, tts, tfs = tr
        den = w * tts - ts * ts
        with np.errstate(invalid="ignore", divide="ignore"):
            slope = np.where(den > 1e-12, (w * tfs - ts * fs) / den, 0.0)
        enough = st.samples >= p.min_samples
        confident = enough & (slope > 0.0)
        depart = enough & (slope < 0.0)
        direction = np.where(confident, 1, np.where(depart, -1, 0)).astype(np.int8)

    acq = st.mode == _M.ACQUIRING
    elapsed = t - st.track_start_s
    decide = acq & (st.samples >= p.min_samples)
    if p.early_decision and p.estimator == "fit":
        # Only the likelihood test has a confidence to stop early on; the FIR
        # trend waits for the whole acquisition window, as in the paper.
        decide &= (elapsed >= p.acquisition_s) | confident | depart
    else:
        decide &= elapsed >= p.acquisition_s
    tk.go(decide & ~depart, _M.RANGING)
    tk.go(decide & depart, _M.DEPARTING)
    # After an approach call, a served-direction payload's zone lies past the
    # RSU: a falling RSSI (a yagi's falls before its pole) is no departure
    # until the late bound of the zone's end is behind by odometry.
    late_end = st.rsu_high_m + st.zone_offset_m + st.zone_length_m
    # (Only once ARMED: the position is then known well enough to say so.)
    zone_ahead = st.have_payload & ~(s >= late_end) & (st.mode == _M.ARMED)
    tk.go(_isin(st.mode, _RANGED) & depart & ~zone_ahead, _M.DEPARTING)
    if p.estimator == "fit":
        # A departure call is revoked if the evidence swings to a confident approach.
        tk.go((st.mode == _M.DEPARTING) & confident & st.have_payload, _M.RANGING)

    # --- ranging: where is the RSU on the odometer axis -----------------------
    updating = _isin(st.mode, _TRACKING) & ~st.frozen
    prev_pos = st.rsu_pos_m.copy()
    prev_low = st.rsu_low_m.copy()
    if p.estimator == "fit":
        pos, sig, low, high = st.bank.rsu_position_m(p.k_sigma)
        st.rsu_pos_m[updating] = pos[updating]
        st.rsu_sigma_m[updating] = sig[updating]
        st.rsu_low_m[updating] = low[updating]
        st.rsu_high_m[updating] = high[updating]
    elif p.estimator == "inversion":
        m = p.pathloss
        d = m.distance_m(fir)
        along = m.along_road_m(d)
        sig_db = m.sigma_db / math.sqrt(taps)
        new_sig = d * math.log(10.0) / (10.0 * m.exponent) * sig_db
        # Keep the most precise inversion so far (the error grows with the
        # distance, so this is the closest approach; it also stops a passed
        # RSU from seeming to move ahead with the vehicle).
        fresh = updating & proc & np.isfinite(fir) & ~(st.rsu_sigma_m <= new_sig)
        st.rsu_pos_m[fresh] = s[fresh] + along[fresh]
        st.rsu_sigma_m[fresh] = new_sig[fresh]
        st.rsu_low_m[fresh] = st.rsu_pos_m[fresh] - p.k_sigma * new_sig[fresh]
        st.rsu_high_m[fresh] = st.rsu_pos_m[fresh] + p.k_sigma * new_sig[fresh]
    else:  # threshold
        crossed = updating & proc & (fir >= p.reference_rssi_dbm)
        st.rsu_pos_m[crossed] = s[crossed] + p.reference_distance_m
        st.rsu_sigma_m[crossed] = 0.0
        st.rsu_low_m[crossed] = st.rsu_pos_m[crossed]
        st.rsu_high_m[crossed] = st.rsu_pos_m[crossed]
        st.frozen[crossed] = True
    # The near-peak cap (on the median and the near bound, not on the late
    # bound: the release waits for the pass detector).
    past_peak = st.pass_smooth_dbm <= st.pass_max_dbm - p.near_hold_db
    past_peak &= st.pass_max_ahead_m <= p.near_window_m
    st.rsu_pos_m[past_peak] = np.fmin(prev_pos, st.rsu_pos_m)[past_peak]
    st.rsu_low_m[past_peak] = np.fmin(prev_low, st.rsu_low_m)[past_peak]
    cap = st.near_cap_m
    st.rsu_pos_m[:] = np.fmin(st.rsu_pos_m, cap + 2.0 * p.fit.peak_sigma_m)
    st.rsu_low_m[:] = np.fmin(st.rsu_low_m, cap - p.k_sigma * p.fit.peak_sigma_m)
    tk.go((st.mode == _M.RANGING) & (st.rsu_sigma_m <= p.arm_sigma_m), _M.ARMED)

    # --- braking point ------------------------------------------------------------
    # Two conditions, either starts braking: the median estimate leaves just
    # the planning deceleration's distance, or the k-sigma near bound leaves
    # just the maximum deceleration's distance.
    ready = _isin(st.mode, _RANGED) | (acq & ~depart)
    ready &= st.have_payload & (st.samples >= p.min_samples)
    # Once the RSU is known to be passed, it is no farther than that point.
    near_low = np.fmin(st.rsu_low_m, st.passed_m)
    trig = ready & _brake_now(
        np.fmin(st.rsu_pos_m, st.passed_m), near_low, st.zone_offset_m, st.zone_speed_mps, s, v, p
    )

    # Fallback: the payload never decoded, but the RSSI says an RSU is near and ahead.
    if p.fallback_enabled and not p.secured:
        fb_cand = (st.mode == _M.DECODING) & ~st.have_payload
        fb_cand &= st.bank.llr > p.direction_llr
        fb_cand &= st.bank.peak_rssi_dbm >= p.reference_rssi_dbm - p.fallback_margin_db
        fb = fb_cand
        if fb_cand.any():
            fpos, fsig, flow, fhigh = st.bank.rsu_position_m(p.k_sigma)
            vzf = np.full(n, p.fallback_zone_speed_mps)
            off = np.full(n, p.fallback_zone_offset_m)
            fb = fb_cand & _brake_now(fpos, flow, off, vzf, s, v, p)
        if fb.any():
            st.fallback[fb] = True
            st.zone_speed_mps[fb] = vzf[fb]
            st.zone_length_m[fb] = p.fallback_zone_length_m
            st.zone_offset_m[fb] = p.fallback_zone_offset_m
            st.rsu_pos_m[fb] = fpos[fb]
            st.rsu_sigma_m[fb] = fsig[fb]
            st.rsu_low_m[fb] = flow[fb]
            st.rsu_high_m[fb] = fhigh[fb]
            trig |= fb

    if trig.any():
        st.limited_since_s[trig] = t[trig]
        tk.go(trig, _M.BRAKING)

    # --- limited episodes: braking, zone, timeouts -------------------------------
    vz = st.zone_speed_mps
    zone_mid = st.rsu_pos_m + st.zone_offset_m
    zone_start = st.rsu_low_m + st.zone_offset_m
    zone_end = st.rsu_high_m + st.zone_offset_m + st.zone_length_m
    limited = _isin(st.mode, _HOLDING)
    timeout = limited & (
        (since_frame > p.beacon_timeout_s) | (t - st.limited_since_s > p.max_limited_s)
    )
    # Once braking, a falling RSSI is not a departure (a yagi's RSSI falls
    # before its pole): the episode ends only past the zone by odometry, from
    # the late bound of the estimate and from the point the RSU was passed,
    # or by the timeouts.
    tk.go(timeout, _M.RELEASING)
    # Frames that stop for ``lost_s`` after the pass detector saw a maximum
    # (behind the yagi, out of its beam) also mark the RSU as passed, here.
    gone = limited & np.isnan(st.passed_m) & (since_frame > p.lost_s)
    gone &= np.isfinite(st.pass_max_dbm)
    st.passed_m[gone] = s[gone]
    passed = st.passed_m - p.pass_credit_m
    zone_start = np.fmin(zone_start, passed + st.zone_offset_m)
    release_at = np.where(
        np.isfinite(passed), np.fmax(zone_end, passed + st.zone_offset_m + st.zone_length_m), np.inf
    )

    braking = st.mode == _M.BRAKING
    tk.go(braking & (s >= zone_start), _M.ZONE)
    zone = st.mode == _M.ZONE
    rel = zone & (s >= release_at)
    tk.go(rel, _M.RELEASING)
    # In the zone with the RSU passed, the rest of the episode is odometry
    # alone (hold the zone speed to ``release_at``): hand it to the odometric
    # hold, go RELEASING (the limit ramps up only once the hold ends) and free
    # the tracker for the next RSU (two zones 250 m apart).
    handover = (st.mode == _M.ZONE) & np.isfinite(release_at) & np.isnan(st.hold_lim_mps)
    if handover.any():
        st.hold_end_m[handover] = release_at[handover]
        st.hold_speed_mps[handover] = vz[handover]
        st.hold_lim_mps[handover] = st.limit_mps[handover]
        st.hold_since_s[handover] = st.limited_since_s[handover]
        tk.go(handover, _M.RELEASING)
    # Remember the RSU released from, so that its back lobe is not re-acquired.
    remember = (rel | handover) & (st.rsu_id >= 0)
    if remember.any():
        ri = np.flatnonzero(remember)
        sid[1:, ri] = sid[:-1, ri]
        st.served_odo_m[1:, ri] = st.served_odo_m[:-1, ri]
        st.served_heard_s[1:, ri] = st.served_heard_s[:-1, ri]
        sid[0, ri] = st.rsu_id[ri]
        st.served_odo_m[0, ri] = s[ri]
        st.served_heard_s[0, ri] = t[ri]

    lim = st.limit_mps
    floor = np.minimum(lim, v) - p.max_decel_mps2 * dt
    braking = st.mode == _M.BRAKING
    zone = st.mode == _M.ZONE
    if braking.any() or zone.any():
        plan = _profile(zone_mid - s, vz, p.plan_decel_mps2)
        hard = _profile(zone_start - s, vz, p.max_decel_mps2)
        target = np.where(zone, vz, np.minimum(plan, hard))
        new = np.maximum(np.maximum(np.minimum(lim, target), floor), vz)
        new = np.minimum(new, lim)
        hold = braking | zone
        lim[hold] = new[hold]

    relm = st.mode == _M.RELEASING
    if relm.any():
        lim[relm] = np.minimum(lim[relm] + p.release_accel_mps2 * dt[relm], release)
        tk.go(relm & (lim >= release), _M.RELEASED)
    free = ~_isin(st.mode, _LIMITED)
    lim[free] = release
    # The odometric hold: the zone speed until ``hold_end_m``, then a ramp up.
    held = np.isfinite(st.hold_lim_mps)
    if held.any():
        hl = st.hold_lim_mps
        inside = held & (s < st.hold_end_m) & (t - st.hold_since_s <= p.max_limited_s)
        hold_floor = np.minimum(hl, v) - p.max_decel_mps2 * dt
        hl[inside] = np.maximum(np.minimum(hl, st.hold_speed_mps), hold_floor)[inside]
        ramp = held & ~inside
        hl[ramp] = hl[ramp] + p.release_accel_mps2 * dt[ramp]
        lim[held] = np.minimum(lim[held], hl[held])
        over = held & (hl >= release)
        hl[over] = np.nan
        st.hold_end_m[over] = np.nan

    # --- outputs -----------------------------------------------------------------
    known_pos = np.isfinite(st.rsu_pos_m)
    dist = np.where(known_pos, st.rsu_pos_m + st.zone_offset_m - s, np.nan)
    changed = st.mode != prev
    return st, Commands(
        limit_mps=lim.copy(),
        state=st.mode.copy(),
        prev_state=prev,
        changed=changed,
        entered=tk.entered,
        distance_estimate_m=dist,
        distance_sigma_m=np.where(known_pos, st.rsu_sigma_m, np.nan),
        direction=np.asarray(direction, dtype=np.int8).copy(),
        fallback=st.fallback.copy(),
        rsu_id=st.rsu_id.copy(),
    )
