"""The IVU controller: one belief per RSU heard, one safety envelope.

One call, :func:`step`, advances every vehicle of a batch by one tick; the
simulator, the SUMO co-simulation, the IVU agent and the HIL rig all call
it, and a batch of one takes the same code path as a batch of a million
(:mod:`rfbump.ivu.kernel`, one compiled pass over the rows).

``params = IvuParams()``
    Frozen, validated; few knobs, each with its unit and where its value
    comes from (below). ``params.tables`` is the site table
    (:mod:`rfbump.ivu.sitetable`).
``state = init_state(n, params)``
    Preallocated structure of arrays, one row per vehicle.
``state, commands = step(state, TickInputs(...), params)``
    ``state`` is updated in place and returned; ``commands`` holds fresh arrays.

What the IVU is told each tick (:class:`TickInputs`): its time, speed and
odometer (the wheel odometry that carries every fix forward); the frames
heard since the last tick (:class:`Frames`: flat, sorted by vehicle; RSSI,
whether the payload decoded and verified, and the payload: zone speed,
length, the zone's offset from the RSU along the road, a marker's distance
to the zone start, the bearing served, the zone start's latitude and
longitude); a marker pass its detector confirmed (:mod:`rfbump.ivu.marker`);
a GNSS fix if the vehicle has a receiver (position, its stated accuracy, the
course); a heading if the vehicle knows one.

How the estimate and the envelope work: :mod:`rfbump.ivu.belief` and
:mod:`rfbump.ivu.kernel`. The paper's rule (brake when the filtered RSSI
reaches -48 dBm) stays as a reference estimator in :mod:`rfbump.ivu.ranging`.

Safety rules (each tested in ``tests/ivu``):

1. the limit never falls faster than ``max_decel_mps2`` below what the
   vehicle does now;
2. the vehicle can always reach the zone speed before the zone start the
   belief puts it short of with probability :math:`1-\\epsilon` (the
   envelope; a property test over generated beliefs);
3. the limit lifts only when the belief puts the vehicle past the zone's end
   with probability :math:`1-\\epsilon`; the only timeout frees a slot once
   the vehicle has driven past anywhere the zone could be;
4. the other carriageway's vehicles are not limited (their belief says the
   zone is not ahead of them);
5. in the secured profile a frame that fails verification is never used;
6. exempt vehicles are never limited.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, fields
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from rfbump import paper
from rfbump.errors import ParameterError
from rfbump.ivu import belief as bf
from rfbump.ivu import kernel as loop
from rfbump.ivu import slots as lay
from rfbump.ivu.sitetable import SiteTables, generic_only
from rfbump.units import kmh_to_mps

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]


class IvuMode(enum.IntEnum):
    """What the controller is doing (codes in :attr:`Commands.state`; reported, not decided on)."""

    LISTENING = 0
    RANGING = 4
    BRAKING = 6
    ZONE = 7
    RELEASED = 9
    IGNORING = 10
    EXEMPT = 11


def _in(name: str, value: Any, lo: float, hi: float, unit: str = "") -> None:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if not (ok and lo <= value <= hi):
        raise ParameterError(name, value, f"[{lo:g}, {hi:g}]{' ' + unit if unit else ''}")


@dataclass(frozen=True)
class IvuParams:
    """The controller's parameters.

    Attributes
    ----------
    eps
        Risk allowed per zone that the vehicle is nearer the zone than the
        envelope assumes, or still in it when released [-]. The design
        choice that trades time for safety (1e-4: a zone met too fast once in
        ten thousand approaches if the models were exact).
    zone_speed_risk
        Risk allowed that the vehicle is above the zone speed (but within
        ``max_zone_speed_mps``, the bump's 12 km/h, less the limiter's
        overshoot) where the zone starts, or once it is left [-]. The zone
        speed is the target, held where the belief puts the zone but for
        this risk; the bump's bound holds at ``eps`` (2e-2: the zone speed
        held from about two deviations out).
    plan_decel_mps2
        Deceleration the envelope plans with [m/s^2]: the comfortable 3.4 of
        the paper (AASHTO), within a wet road's 0.4 g.
    max_decel_mps2
        The limit never falls faster than this below the speed [m/s^2]: the
        paper's :math:`\\mu g`.
    limiter_lag_s
        The limiter's and brakes' response time the envelope allows for [s]
        (the fleet's slowest actuator, a truck's 0.5 s, plus the limiter's 0.1 s).
    limiter_overshoot_mps
        How far above a steady limit the vehicle's speed may go [m/s]: the
        bump's bound is planned this much under ``max_zone_speed_mps``. (In
        the simulator's vehicle model a limit stepped up overshoots by up to
        0.4 km/h; 1 km/h allowed.)
    odometer_scale_sd
        Wheel odometry's scale error [-] (tyre wear and pressure: about 1 %).
        Over the distance odometry carries a fix it adds, in quadrature, a
        normal error to where the zone is; a distance left to brake in is
        taken three of these short.
    rssi_offset_sd_db
        A receiver's RSSI offset against the survey's, constant over a pass
        [dB]: its antenna, mounting, cable and calibration, and the survey
        vehicle's own (a few dB each way between installations).
    rssi_tempering
        The power :math:`\\beta` the RSSI likelihood is raised to [-]: what the
        survey's profile and noise model leave out makes a frame worth less
        than they say. 0.7: on development sites (the shipped highway and
        drawn sites of development seeds) the belief's probability integral
        transform at the zone start is then near uniform in its lower tail
        (1 % and 0.1 % quantiles met by 0.7-0.9 % and 0.05-0.1 % of
        vehicles), where 1.0 gave 2-5 % and 0.5-1 %.
    marker_sigma_m
        A marker pass's position error [m] (the detector's, surveyed: 1-2 m).
    marker_miss_prob
        The chance that the detector misses a marker's pass [-]: how much a
        pass not yet seen counts against the vehicle being past the marker
        (0: not at all). 0.02, above the rate measured on the 16 development
        sites (79 of 13,050 passes, 0.61 %, at most 0.73 % at 95 %:
        ``scripts/marker_miss_rate.py``). It is counted once, for the pass
        of the marker nearest the zone; both passes of a group were missed
        4 times in 6,525 (0.061 %), far more often than two independent
        misses would be.
    gnss_bias_m, gnss_bias_tau_s
        A consumer receiver's slowly wandering bias: its deviation [m] and
        correlation time [s] (multipath and atmosphere; 2 m, 60 s).
    gnss_floor_m
        Least white error taken from a fix, whatever accuracy it claims [m].
    gnss_gate
        A fix beyond this many standard deviations of the filter's prediction
        is not used (a multipath jump) [-].
    gnss_fault_s
        Longer than a multipath jump lasts [s]: the filter is trusted once it
        has agreed with every fix for this long, and restarted when it has
        disagreed with every fix for this long.
    gnss_undetected_m
        The deviation a fault under the gate (a small jump, a slow drag) adds
        to the filter's zone start [m], in quadrature with its own.
    gnss_max_sigma_m
        A fix claiming worse accuracy than this counts as no fix [m].
    heading_tolerance_deg
        A heading within this of the zone's bearing is its carriageway, within
        this of the opposite the other one [deg].
    release_limit_mps
        The speed limiter's own ceiling, where the limit goes back to [m/s]
        (paper: 120 km/h).
    max_zone_speed_mps
        Largest zone speed a payload may ask for [m/s] (paper: 12 km/h).
    secured
        Only frames whose signature verified are used.
    fallback_enabled
        Frames heard whose payload does not decode mean the paper's zone
        (6 km/h over 20 m, 80 m past the pole).
    slot_timeout_s
        An RSU not heard for this long, once the vehicle has driven past
        anywhere its zone could be, is forgotten [s].
    detect_dbm
        The weakest frame the receiver detects [dBm] (the sensitivity less its
        preamble-detection margin, 3 dB).
    beacon_rate_hz
        The RSUs' beacon rate [Hz]: two periods without a frame are a silence.
    tables
        The site table: each RSU's surveyed RSSI profiles and noise.
    """

    eps: float = 1e-4
    zone_speed_risk: float = 0.02
    plan_decel_mps2: float = paper.COMFORT_DECEL_MPS2
    max_decel_mps2: float = paper.MU * paper.G_MPS2
    limiter_lag_s: float = 0.6
    limiter_overshoot_mps: float = kmh_to_mps(1.0)
    odometer_scale_sd: float = 0.005
    rssi_offset_sd_db: float = 3.0
    rssi_tempering: float = 0.7
    marker_sigma_m: float = 0.5
    marker_miss_prob: float = 0.02
    gnss_bias_m: float = 2.0
    gnss_bias_tau_s: float = 60.0
    gnss_floor_m: float = 1.0
    gnss_gate: float = 3.0
    gnss_fault_s: float = 8.0
    gnss_undetected_m: float = 1.5
    gnss_max_sigma_m: float = 10.0
    heading_tolerance_deg: float = 60.0
    release_limit_mps: float = kmh_to_mps(paper.MAX_SPEED_KMH)
    max_zone_speed_mps: float = kmh_to_mps(paper.BUMP_SPEED_MAX_KMH)
    secured: bool = False
    fallback_enabled: bool = True
    slot_timeout_s: float = 60.0
    detect_dbm: float = paper.RX_SENSITIVITY_DBM - 3.0
    beacon_rate_hz: float = 10.0
    tables: SiteTables = field(default_factory=generic_only, compare=False, repr=False)

    def __post_init__(self) -> None:
        _in("eps", self.eps, 1e-12, 0.1)
        _in("zone_speed_risk", self.zone_speed_risk, self.eps, 0.5)
        _in("plan_decel_mps2", self.plan_decel_mps2, 0.3, 10.0, "m/s^2")
        _in("max_decel_mps2", self.max_decel_mps2, 0.5, 15.0, "m/s^2")
        _in("limiter_lag_s", self.limiter_lag_s, 0.0, 5.0, "s")
        _in("limiter_overshoot_mps", self.limiter_overshoot_mps, 0.0, 5.0, "m/s")
        _in("odometer_scale_sd", self.odometer_scale_sd, 0.0, 0.1)
        _in("rssi_offset_sd_db", self.rssi_offset_sd_db, 0.0, 20.0, "dB")
        _in("rssi_tempering", self.rssi_tempering, 0.05, 1.0)
        _in("marker_sigma_m", self.marker_sigma_m, 0.05, 50.0, "m")
        _in("marker_miss_prob", self.marker_miss_prob, 0.0, 1.0)
        _in("gnss_bias_m", self.gnss_bias_m, 0.01, 100.0, "m")
        _in("gnss_bias_tau_s", self.gnss_bias_tau_s, 0.1, 1e5, "s")
        _in("gnss_floor_m", self.gnss_floor_m, 0.01, 100.0, "m")
        _in("gnss_gate", self.gnss_gate, 1.0, 100.0)
        _in("gnss_fault_s", self.gnss_fault_s, 0.0, 600.0, "s")
        _in("gnss_undetected_m", self.gnss_undetected_m, 0.0, 100.0, "m")
        _in("gnss_max_sigma_m", self.gnss_max_sigma_m, 0.1, 1000.0, "m")
        _in("heading_tolerance_deg", self.heading_tolerance_deg, 1.0, 89.0, "deg")
        _in("release_limit_mps", self.release_limit_mps, 1.0, 100.0, "m/s")
        _in("max_zone_speed_mps", self.max_zone_speed_mps, 0.1, 50.0, "m/s")
        _in("slot_timeout_s", self.slot_timeout_s, 1.0, 1e5, "s")
        _in("detect_dbm", self.detect_dbm, -150.0, 0.0, "dBm")
        _in("beacon_rate_hz", self.beacon_rate_hz, 0.1, 1000.0, "Hz")
        if self.plan_decel_mps2 > self.max_decel_mps2:
            raise ParameterError(
                "plan_decel_mps2",
                self.plan_decel_mps2,
                f"<= max_decel_mps2 ({self.max_decel_mps2})",
            )
        for name in ("secured", "fallback_enabled"):
            if not isinstance(getattr(self, name), bool):
                raise ParameterError(name, getattr(self, name), "true or false")
        if not isinstance(self.tables, SiteTables):
            raise ParameterError("tables", type(self.tables).__name__, "a SiteTables")


def packed(params: IvuParams) -> FloatArray:
    """The parameters as the compiled loop reads them (order of :mod:`rfbump.ivu.slots`' P_*)."""
    p = np.zeros(lay.P_COUNT)
    p[lay.P_EPS] = params.eps
    p[lay.P_PLAN] = params.plan_decel_mps2
    p[lay.P_MAXDEC] = params.max_decel_mps2
    p[lay.P_LAG] = params.limiter_lag_s
    p[lay.P_ODO] = params.odometer_scale_sd
    p[lay.P_TARGET] = params.zone_speed_risk
    p[lay.P_OVERSHOOT] = params.limiter_overshoot_mps
    p[lay.P_RX_SD] = params.rssi_offset_sd_db
    p[lay.P_TEMPER] = params.rssi_tempering
    p[lay.P_G_FAULT_S] = params.gnss_fault_s
    p[lay.P_G_UNDETECTED] = params.gnss_undetected_m
    p[lay.P_MK_SIGMA] = params.marker_sigma_m
    p[lay.P_MK_MISS] = params.marker_miss_prob
    p[lay.P_G_BIAS] = params.gnss_bias_m
    p[lay.P_G_TAU] = params.gnss_bias_tau_s
    p[lay.P_G_FLOOR] = params.gnss_floor_m
    p[lay.P_G_GATE] = params.gnss_gate
    p[lay.P_G_MAXSIG] = params.gnss_max_sigma_m
    p[lay.P_HEAD_TOL] = params.heading_tolerance_deg
    p[lay.P_RELEASE] = params.release_limit_mps
    p[lay.P_SECURED] = 1.0 if params.secured else 0.0
    p[lay.P_FALLBACK] = 1.0 if params.fallback_enabled else 0.0
    p[lay.P_SLOT_TIMEOUT] = params.slot_timeout_s
    p[lay.P_VZ_MAX] = params.max_zone_speed_mps
    p[lay.P_FB_SPEED] = kmh_to_mps(paper.FALLBACK_ZONE_SPEED_KMH)
    p[lay.P_FB_LENGTH] = paper.FALLBACK_ZONE_LENGTH_M
    p[lay.P_FB_OFFSET] = paper.RSU_BEFORE_BUMP_M
    p[lay.P_DETECT] = params.detect_dbm
    p[lay.P_BEACON_HZ] = params.beacon_rate_hz
    return p


@dataclass
class IvuState:
    """Per-vehicle state, structure of arrays (layouts in :mod:`rfbump.ivu.slots`)."""

    SF: FloatArray  # (n, SLOTS, SF_ROWS)
    SI: IntArray  # (n, SLOTS, SI_ROWS)
    HF: FloatArray  # (n, SLOTS, 2, HF_ROWS)
    GP: FloatArray  # (n, SLOTS, 2, CELLS): the beliefs' cell masses
    GM: FloatArray  # (n, SLOTS, 2, 2 CELLS): the cells' shadowing and offset means [dB]
    GF: FloatArray  # (n, SLOTS, GF_ROWS): GNSS filters
    VF: FloatArray  # (n, VF_ROWS)
    VI: IntArray  # (n, VI_ROWS)
    IG: FloatArray  # (n, IGNORED, IG_ROWS): RSUs set aside

    @property
    def n(self) -> int:
        return int(self.VF.shape[0])

    @property
    def mode(self) -> IntArray:
        return self.VI[:, lay.VI_MODE]

    @property
    def limit_mps(self) -> FloatArray:
        return self.VF[:, lay.VF_LIMIT]

    def listening_since(self, odometer_m: float | FloatArray) -> None:
        """Set the odometer from which the IVUs have been listening (default: their first tick).

        A pole passed while listening would have been heard; one passed before
        may have its zone still ahead when the RSU is first heard.
        """
        self.VF[:, lay.VF_START] = odometer_m

    def no_pole_before(self, odometer_m: float | FloatArray) -> None:
        """Tell the IVUs that no RSU stands before this odometer reading (default: unknown).

        Where a vehicle came onto a road whose RSUs it did not hear before (the
        simulator's road start): a zone it may already be in has its pole after it.
        """
        self.VF[:, lay.VF_POLES_AFTER] = odometer_m

    def rows(self, lo: int, hi: int) -> IvuState:
        """Rows ``lo..hi-1`` as a state of their own (views: stepping it updates these rows)."""
        return IvuState(**{f.name: getattr(self, f.name)[lo:hi] for f in fields(self)})

    def permute(self, lo: int, hi: int, order: IntArray) -> None:
        """Reorder rows [lo, hi) in place: row ``lo + j`` takes row ``order[j]``."""
        for f in fields(self):
            a = getattr(self, f.name)
            a[lo:hi] = a[order]

    def binding(self, rows: IntArray) -> tuple[FloatArray, FloatArray]:
        """For ``rows``: the binding slot's zone start at the risk quantile [m, odometer] and
        its weight of "this carriageway" (NaN where no slot binds)."""
        k = self.VI[rows, lay.VI_SLOT]
        ok = k >= 0
        kk = np.where(ok, k, 0)
        z = np.where(ok, self.SF[rows, kk, lay.SF_ZLO], np.nan)
        w = np.where(ok, self.SF[rows, kk, lay.SF_W], np.nan)
        return z, w


def init_state(n: int, params: IvuParams | None = None) -> IvuState:
    """A fresh state for ``n`` vehicles: no RSU heard, the limit at the release speed."""
    p = params or IvuParams()
    if not (isinstance(n, int) and 0 <= n <= 100_000_000):
        raise ParameterError("n", n, "an integer in [0, 1e8]")
    K, C = lay.SLOTS, bf.CELLS
    si = np.zeros((n, K, lay.SI_ROWS), dtype=np.int64)
    si[:, :, lay.SI_ID] = -1
    vf = np.zeros((n, lay.VF_ROWS))
    vf[:, lay.VF_LIMIT] = p.release_limit_mps
    vf[:, lay.VF_UNDECODED] = 0.0
    vf[:, lay.VF_START] = math.nan
    vf[:, lay.VF_POLES_AFTER] = -math.inf
    vf[:, lay.VF_LAST_T] = math.nan
    vf[:, lay.VF_PEND_ID] = math.nan
    return IvuState(
        SF=np.full((n, K, lay.SF_ROWS), np.nan),
        SI=si,
        HF=np.zeros((n, K, 2, bf.HF_ROWS)),
        GP=np.zeros((n, K, 2, C)),
        GM=np.zeros((n, K, 2, 2 * C)),
        GF=np.zeros((n, K, bf.GF_ROWS)),
        VF=vf,
        VI=np.zeros((n, lay.VI_ROWS), dtype=np.int64),
        IG=np.tile(np.array([-1.0, -math.inf, 0.0, 0.5]), (n, lay.IGNORED, 1)),
    )


def _arr(x: npt.ArrayLike, n: int, dtype: type, name: str) -> npt.NDArray[Any]:
    a: npt.NDArray[Any] = np.asarray(x, dtype=dtype)
    if a.ndim == 0:
        return np.full(n, a, dtype=dtype)
    if a.shape != (n,):
        raise ParameterError(name, a.shape, f"a scalar or shape ({n},)")
    return np.ascontiguousarray(a)


FRAME_DTYPES: dict[str, Any] = {
    "vehicle": np.int64,
    "rsu_id": np.int64,
    "rssi_dbm": np.float64,
    "decoded": np.bool_,
    "verified": np.bool_,
    "zone_speed_kmh": np.float64,
    "zone_length_m": np.float64,
    "zone_offset_m": np.float64,
    "marker_offset_m": np.float64,
    "bearing_deg": np.float64,
    "zone_lat_deg": np.float64,
    "zone_lon_deg": np.float64,
}


@dataclass
class Frames:
    """The frames of one tick, flat, sorted by ``vehicle`` (shapes ``(m,)``).

    ``zone_offset_m``: from the RSU to the zone's start along the served
    direction; ``marker_offset_m``: from the RSU's marker to the zone start
    (NaN: no marker); ``bearing_deg``: of the served direction of travel
    (NaN: unknown); ``zone_lat_deg``/``zone_lon_deg``: the zone start (NaN:
    not announced). Payload fields are read only where ``decoded``.
    ``odometer_m``: where each frame was heard (None, or NaN: at the tick's
    odometer; a receiver whose frames arrive between ticks gives it).
    """

    vehicle: IntArray
    rsu_id: IntArray
    rssi_dbm: FloatArray
    decoded: BoolArray
    verified: BoolArray
    zone_speed_kmh: FloatArray
    zone_length_m: FloatArray
    zone_offset_m: FloatArray
    marker_offset_m: FloatArray
    bearing_deg: FloatArray
    zone_lat_deg: FloatArray
    zone_lon_deg: FloatArray
    odometer_m: FloatArray | None = None

    @classmethod
    def empty(cls) -> Frames:
        return cls(**{k: np.zeros(0, dtype=d) for k, d in FRAME_DTYPES.items()})

    @classmethod
    def make(cls, vehicle: npt.ArrayLike, **fields_: npt.ArrayLike) -> Frames:
        """Frames of the given vehicles; other fields broadcast (defaults: the paper's zone)."""
        v = np.atleast_1d(np.asarray(vehicle, dtype=np.int64))
        m = v.size
        defaults: dict[str, Any] = {
            "rsu_id": 0, "rssi_dbm": np.nan, "decoded": True, "verified": True,
            "zone_speed_kmh": paper.BUMP_SPEED_KMH, "zone_length_m": paper.ZONE_LENGTH_M,
            "zone_offset_m": paper.RSU_BEFORE_BUMP_M, "marker_offset_m": np.nan,
            "bearing_deg": np.nan, "zone_lat_deg": np.nan, "zone_lon_deg": np.nan,
        }  # fmt: skip
        for k in fields_:
            if k not in defaults and k != "odometer_m":
                names = ", ".join(sorted([*defaults, "odometer_m"]))
                raise ParameterError("Frames field", k, names)
        values = {k: _arr(fields_.get(k, d), m, FRAME_DTYPES[k], k) for k, d in defaults.items()}
        odo = None
        if "odometer_m" in fields_:
            odo = _arr(fields_["odometer_m"], m, np.float64, "odometer_m")
        if m > 1 and (np.diff(v) < 0).any():
            order = np.argsort(v, kind="stable")
            v = v[order]
            values = {k: a[order] for k, a in values.items()}
            odo = None if odo is None else odo[order]
        return cls(vehicle=v, **values, odometer_m=odo)


@dataclass
class TickInputs:
    """What the IVU learns in one tick; per-vehicle arrays of shape ``(n,)``.

    ``marker_rsu_id``/``marker_odometer_m``/``marker_lead``: a marker pass
    its detector confirmed this tick (-1: none), the odometer at the marker,
    and whether it was its group's lead (its frames announce the zone
    :data:`rfbump.protocol.frame.MARKER_LEAD_M` further than the beacon does).
    ``marker_distance_m``/``marker_zone_speed_kmh``/``marker_zone_length_m``:
    what the marker's own frames announce (NaN: not known), used only while its
    RSU's beacon is unheard (:func:`rfbump.ivu.fixes._unannounced`).
    ``gnss_*``: the latest fix (``gnss_valid`` False: none), its stated
    accuracy [m], course over ground [deg] (NaN: unknown) and time [s].
    ``heading_deg``: a heading from the vehicle itself (NaN: none).
    """

    time_s: FloatArray
    speed_mps: FloatArray
    odometer_m: FloatArray
    exempt: BoolArray
    frames: Frames
    heading_deg: FloatArray
    marker_rsu_id: IntArray
    marker_odometer_m: FloatArray
    marker_lead: BoolArray
    marker_distance_m: FloatArray
    marker_zone_speed_kmh: FloatArray
    marker_zone_length_m: FloatArray
    gnss_valid: BoolArray
    gnss_lat_deg: FloatArray
    gnss_lon_deg: FloatArray
    gnss_sigma_m: FloatArray
    gnss_course_deg: FloatArray
    gnss_time_s: FloatArray

    @classmethod
    def make(
        cls,
        n: int,
        *,
        time_s: npt.ArrayLike,
        speed_mps: npt.ArrayLike,
        odometer_m: npt.ArrayLike,
        frames: Frames | None = None,
        exempt: npt.ArrayLike = False,
        heading_deg: npt.ArrayLike = np.nan,
        marker_rsu_id: npt.ArrayLike = -1,
        marker_odometer_m: npt.ArrayLike = np.nan,
        marker_lead: npt.ArrayLike = False,
        marker_distance_m: npt.ArrayLike = np.nan,
        marker_zone_speed_kmh: npt.ArrayLike = np.nan,
        marker_zone_length_m: npt.ArrayLike = np.nan,
        gnss_valid: npt.ArrayLike = False,
        gnss_lat_deg: npt.ArrayLike = np.nan,
        gnss_lon_deg: npt.ArrayLike = np.nan,
        gnss_sigma_m: npt.ArrayLike = np.nan,
        gnss_course_deg: npt.ArrayLike = np.nan,
        gnss_time_s: npt.ArrayLike | None = None,
    ) -> TickInputs:
        """Build inputs for ``n`` vehicles, broadcasting scalars and checking shapes."""
        f, b, i = np.float64, np.bool_, np.int64
        t = _arr(time_s, n, f, "time_s")
        fr = frames if frames is not None else Frames.empty()
        if fr.vehicle.size and (fr.vehicle.min() < 0 or fr.vehicle.max() >= n):
            raise ParameterError("frames.vehicle", int(fr.vehicle.max()), f"in [0, {n})")
        return cls(
            time_s=t,
            speed_mps=_arr(speed_mps, n, f, "speed_mps"),
            odometer_m=_arr(odometer_m, n, f, "odometer_m"),
            exempt=_arr(exempt, n, b, "exempt"),
            frames=fr,
            heading_deg=_arr(heading_deg, n, f, "heading_deg"),
            marker_rsu_id=_arr(marker_rsu_id, n, i, "marker_rsu_id"),
            marker_odometer_m=_arr(marker_odometer_m, n, f, "marker_odometer_m"),
            marker_lead=_arr(marker_lead, n, b, "marker_lead"),
            marker_distance_m=_arr(marker_distance_m, n, f, "marker_distance_m"),
            marker_zone_speed_kmh=_arr(marker_zone_speed_kmh, n, f, "marker_zone_speed_kmh"),
            marker_zone_length_m=_arr(marker_zone_length_m, n, f, "marker_zone_length_m"),
            gnss_valid=_arr(gnss_valid, n, b, "gnss_valid"),
            gnss_lat_deg=_arr(gnss_lat_deg, n, f, "gnss_lat_deg"),
            gnss_lon_deg=_arr(gnss_lon_deg, n, f, "gnss_lon_deg"),
            gnss_sigma_m=_arr(gnss_sigma_m, n, f, "gnss_sigma_m"),
            gnss_course_deg=_arr(gnss_course_deg, n, f, "gnss_course_deg"),
            gnss_time_s=t.copy() if gnss_time_s is None else _arr(gnss_time_s, n, f, "gnss_time_s"),
        )


@dataclass
class Commands:
    """What the controller outputs in one tick (fresh arrays, shapes ``(n,)``).

    ``limit_mps``: the limit to command; ``state``/``prev_state``:
    :class:`IvuMode` codes; ``distance_estimate_m``: median distance to the
    start of the zone the limit is for (NaN: none), ``distance_sigma_m`` its
    spread; ``direction`` +1 (approaching a zone), -1 (every RSU heard is the
    other carriageway's), 0; ``rsu_id`` of the binding zone; ``alarm``: GNSS
    and the radio disagree beyond their errors (a spoofer, a wrong survey);
    ``fallback``: the binding zone is the undecoded-payload fallback's.
    """

    limit_mps: FloatArray
    state: npt.NDArray[np.int8]
    prev_state: npt.NDArray[np.int8]
    changed: BoolArray
    distance_estimate_m: FloatArray
    distance_sigma_m: FloatArray
    direction: npt.NDArray[np.int8]
    rsu_id: IntArray
    alarm: BoolArray
    fallback: BoolArray


class Transition(NamedTuple):
    """One vehicle's change of mode in a tick."""

    vehicle: int
    from_mode: IvuMode
    to_mode: IvuMode


def transitions(commands: Commands) -> list[Transition]:
    """The tick's changes of mode, for logs."""
    out = []
    for i in np.flatnonzero(commands.changed):
        out.append(
            Transition(
                int(i), IvuMode(int(commands.prev_state[i])), IvuMode(int(commands.state[i]))
            )
        )
    return out


def _first_index(vehicle: IntArray, n: int) -> IntArray:
    return np.searchsorted(vehicle, np.arange(n + 1)).astype(np.int64)


def step(state: IvuState, inputs: TickInputs, params: IvuParams) -> tuple[IvuState, Commands]:
    """Advance every vehicle by one tick (see the module docstring)."""
    n = state.n
    fr = inputs.frames
    o_limit = np.empty(n)
    o_mode = np.empty(n, dtype=np.int64)
    o_prev = np.empty(n, dtype=np.int64)
    o_dist = np.empty(n)
    o_sd = np.empty(n)
    o_dir = np.empty(n, dtype=np.int64)
    o_rsu = np.empty(n, dtype=np.int64)
    o_alarm = np.empty(n, dtype=np.bool_)
    o_fb = np.empty(n, dtype=np.bool_)
    tb = params.tables
    f_odo = fr.odometer_m if fr.odometer_m is not None else np.full(fr.rssi_dbm.shape, np.nan)
    loop.step_rows(
        n, inputs.time_s, inputs.speed_mps, inputs.odometer_m, inputs.exempt, inputs.heading_deg,
        _first_index(fr.vehicle, n), fr.rsu_id, fr.rssi_dbm, fr.decoded, fr.verified,
        kmh_to_mps(fr.zone_speed_kmh), fr.zone_length_m, fr.zone_offset_m, fr.marker_offset_m,
        fr.bearing_deg, fr.zone_lat_deg, fr.zone_lon_deg, f_odo,
        inputs.marker_rsu_id, inputs.marker_odometer_m, inputs.marker_lead,
        inputs.marker_distance_m, kmh_to_mps(inputs.marker_zone_speed_kmh),
        inputs.marker_zone_length_m,
        inputs.gnss_valid, inputs.gnss_lat_deg, inputs.gnss_lon_deg, inputs.gnss_sigma_m,
        inputs.gnss_course_deg, inputs.gnss_time_s,
        _packed_cached(params), tb.tab, tb.noise, tb.ids,
        state.SF, state.SI, state.HF, state.GP, state.GM, state.GF, state.VF, state.VI,
        state.IG, _scratch(),
        o_limit, o_mode, o_prev, o_dist, o_sd, o_dir, o_rsu, o_alarm, o_fb,
    )  # fmt: skip
    cmd = Commands(
        limit_mps=o_limit,
        state=o_mode.astype(np.int8),
        prev_state=o_prev.astype(np.int8),
        changed=o_mode != o_prev,
        distance_estimate_m=o_dist,
        distance_sigma_m=o_sd,
        direction=o_dir.astype(np.int8),
        rsu_id=o_rsu,
        alarm=o_alarm,
        fallback=o_fb,
    )
    return state, cmd


_PACKED: dict[int, tuple[IvuParams, FloatArray]] = {}


def _scratch() -> FloatArray:
    """Scratch cells for one call of the tick: its own, since the tick releases the GIL
    and two threads' ticks may run at once (``tests/ivu/test_threads.py``)."""
    return np.zeros(bf.SCRATCH_CELLS)


def _packed_cached(params: IvuParams) -> FloatArray:
    got = _PACKED.get(id(params))
    if got is None or got[0] is not params:
        if len(_PACKED) > 64:
            _PACKED.clear()
        got = _PACKED[id(params)] = (params, packed(params))
    return got[1]


def warm_up(params: IvuParams | None = None) -> None:
    """Compile the loop now (a fresh tree's first call compiles it; the daemon does it first)."""
    p = params or IvuParams()
    st = init_state(1, p)
    fr = Frames.make([0], rssi_dbm=-70.0)
    step(st, TickInputs.make(1, time_s=0.0, speed_mps=10.0, odometer_m=0.0, frames=fr), p)


def same_layout(a: Any, b: Any) -> bool:
    """Whether two states have the same fields, shapes and dtypes (a saved state is usable)."""
    if type(a) is not type(b):
        return False
    for f in fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if not (isinstance(x, np.ndarray) and isinstance(y, np.ndarray)):
            return False
        if x.shape[1:] != y.shape[1:] or x.dtype != y.dtype:
            return False
    return True
