"""One chunk of vehicles, from the first tick to the last (the engine's inner loop).

:class:`Chunk` holds a chunk's vehicles as structure of arrays and steps
them tick by tick (see :mod:`rfbump.sim.engine` for the tick): arrivals,
the radio (:func:`rfbump.sim.kernels.links`), the markers' frames and the
GNSS fixes (:mod:`rfbump.sim.sensors`), the IVU controller
(:func:`rfbump.ivu.controller.step`) or the oracle
(:func:`rfbump.sim.kernels.oracle`), then dynamics and book-keeping
(:func:`rfbump.sim.kernels.post_tick`), events and traces. Vehicles that
left the road are moved out of the window now and then, so that every call
works on vehicles still on it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from rfbump import paper
from rfbump.ivu import controller as ivu
from rfbump.ivu import marker as mk
from rfbump.ivu.geometry import offset_array
from rfbump.sim import kernels as K
from rfbump.sim import sensors
from rfbump.units import mps_to_kmh

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

# A limit this far below the speed makes the limiter brake the vehicle [m/s].
BINDING_MARGIN_MPS = 0.3
# While braking or in a zone, a limit this far below the speed acts [m/s].
LIMIT_AT_SPEED_MPS = 0.05
# Ranging errors are histogrammed in bins of this width up to RANGING_MAX_M [m].
RANGING_BIN_M = 0.25
RANGING_MAX_M = 2000.0
# The window is compacted once this many (and a quarter) of its vehicles left.
_COMPACT_MIN = 256

EVENT_NAMES = (
    "entered",
    "ivu_zone",
    "first_frame",
    "first_decode",
    "direction_decided",
    "trigger",
    "false_braking",
    "zone_entered",
    "zone_left",
    "released",
    "exited",
)
EVENT_CODE = {name: i for i, name in enumerate(EVENT_NAMES)}
EVENT_KEYS = ("vehicle", "time_s", "x_m", "event", "rsu_id", "value", "phase")
#: Columns of :attr:`SimResult.frames`: every frame a traced vehicle detected
#: (``RunOptions.record_frames``), from every RSU.
FRAME_KEYS = ("time_s", "vehicle", "x_m", "lane", "direction", "rsu_id", "rssi_dbm", "decoded")
#: Columns of :attr:`SimResult.traces`: per tick, what the controller saw at the
#: start of the tick and what it commanded, and its belief behind the command:
#: the odometer it counts in, how far the zone start is by its median and by
#: its risk quantile, the weight of "this carriageway", how many frames it
#: heard, a marker fix (its offset on the odometer, the marker's RSU, where
#: the fix puts the vehicle on the road, and whether the marker leads its
#: group), GNSS's along-road error and the alarm.
TRACE_KEYS = (
    "time_s",
    "vehicle",
    "x_m",
    "speed_mps",
    "accel_mps2",
    "limit_mps",
    "rssi_dbm",
    "frames",
    "tracked_rsu_id",
    "distance_estimate_m",
    "distance_sigma_m",
    "true_distance_m",
    "direction",
    "state",
    "odometer_m",
    "ivu_zone_low_m",
    "ivu_weight",
    "marker_fix",
    "marker_rsu",
    "marker_x_m",
    "marker_lead",
    "gnss_error_m",
    "alarm",
)

_MODE = ivu.IvuMode


def _mode_table(modes: tuple[int, ...]) -> BoolArray:
    table = np.zeros(max(int(m) for m in _MODE) + 1, dtype=np.bool_)
    table[list(modes)] = True
    return table


_LIMITING = _mode_table((int(_MODE.BRAKING), int(_MODE.ZONE)))


class _Events:
    """Event rows of one chunk; ``phase`` orders events within a tick."""

    def __init__(self) -> None:
        self.cols: dict[str, list[npt.NDArray[Any]]] = {k: [] for k in EVENT_KEYS}

    def add(
        self,
        gid: IntArray,
        t: float,
        x: FloatArray,
        name: str,
        phase: int,
        rsu: IntArray | int = -1,
        value: FloatArray | float = np.nan,
    ) -> None:
        if gid.size == 0:
            return
        c = self.cols
        c["vehicle"].append(gid.astype(np.int64))
        c["time_s"].append(np.full(gid.size, t))
        c["x_m"].append(np.asarray(x, dtype=np.float64).copy())
        c["event"].append(np.full(gid.size, EVENT_CODE[name], dtype=np.int8))
        c["rsu_id"].append(np.broadcast_to(np.asarray(rsu, dtype=np.int64), gid.shape).copy())
        c["value"].append(np.broadcast_to(np.asarray(value, dtype=np.float64), gid.shape).copy())
        c["phase"].append(np.full(gid.size, phase, dtype=np.int16))

    def arrays(self) -> dict[str, npt.NDArray[Any]]:
        dtypes = {"vehicle": np.int64, "event": np.int8, "rsu_id": np.int64, "phase": np.int16}
        return {
            k: (np.concatenate(v) if v else np.zeros(0, dtype=dtypes.get(k, np.float64)))
            for k, v in self.cols.items()
        }


def _py(fn: Any) -> Any:
    """The plain-Python function behind a Numba dispatcher (itself without Numba)."""
    return getattr(fn, "py_func", fn)


class Chunk:
    """A chunk's vehicles and everything that steps them (see the module docstring)."""

    def __init__(self, sh: Any, ci: dict[str, Any]) -> None:
        self.sh = sh
        self.sc = sh.scenario
        use_jit = sh.jit and K.HAVE_NUMBA
        pick: Any = (lambda f: f) if use_jit else _py
        self.k_pairs, self.k_links = pick(K.select_pairs), pick(K.links)
        self.k_post, self.k_oracle = pick(K.post_tick), pick(K.oracle)
        self.k_frames, self.k_gnss = pick(K.frames_of), pick(sensors.gnss_tick)
        self.k_markers = pick(sensors.marker_tick)
        m = self.m = int(ci["gid"].shape[0])
        nr = sh.rsu_x.shape[0]
        F = self.F = np.zeros((K.F_ROWS, m))
        I = self.I = np.zeros((K.I_ROWS, m), dtype=np.int64)
        R = self.R = np.zeros((K.R_ROWS, nr, m))
        F[K.F_X] = ci["entry"]
        F[K.F_V] = ci["desired"]
        F[K.F_LIMIT] = sh.release_mps
        F[K.F_DESIRED] = ci["desired"]
        F[K.F_EXIT] = ci["exit"]
        F[K.F_DIR] = ci["direction"]
        for row, key in (
            (K.F_MASS, "mass"), (K.F_CDA, "cda"), (K.F_CRR, "crr"), (K.F_POWER, "power_w"),
            (K.F_AMAX, "a_max"), (K.F_ALPHA, "alpha"), (K.F_LENGTH, "length"),
            (K.F_BRAKE, "brake_max"),
        ):  # fmt: skip
            F[row] = ci[key]
        F[K.F_SPAWN] = ci["spawn"]
        F[[K.F_EXIT_S, K.F_FINAL_LIMIT, K.F_FINAL_SPEED, K.F_TDIST]] = np.nan
        F[K.F_XOLD] = ci["entry"]
        I[K.I_GID] = ci["gid"]
        I[K.I_LANE] = ci["lane"]
        I[K.I_LEADER] = ci["leader"]
        I[K.I_FINAL_STATE] = -1
        I[K.I_PREV_CODE] = -1
        R[[K.R_SH_K, K.R_SHADOW_X, K.R_ZONE_V, K.R_ZONE_VMAX, K.R_ZONE_T]] = np.nan
        R[[K.R_TRIG_X, K.R_TRIG_V, K.R_IVU_ERR]] = np.nan
        R[K.R_SERVED] = ci["served"].T
        self.lane_y = ci["lane_y"].copy()
        self.exempt = np.asarray(ci["exempt"], dtype=np.bool_).copy()
        self.scale = np.zeros(m)
        sensors.odometer_scale(I[K.I_GID], sh.base_seed, self.sc.odometer_scale_sd, self.scale)
        self.rx_z = K.receiver_z(sh.base_seed, I[K.I_GID])
        self.zbits = np.zeros((nr, m), dtype=np.int8)
        self.state = ivu.init_state(m, sh.params) if sh.params is not None else None
        if self.state is not None:
            # The simulated road begins where its RSUs begin: its vehicles come
            # from a road they did not hear them on, odometers starting at 0.
            self.state.no_pole_before(0.0)

        self.MK = mk.init(m)
        nm = sh.marker_x.shape[0]
        self.MS = np.full((sensors.MS_ROWS, nm, m), np.nan)
        self.G = np.zeros((sensors.G_ROWS, m))
        self.G[sensors.G_EPOCH] = -1.0
        self.g_out = {
            "valid": np.zeros(m, dtype=np.bool_), "along": np.zeros(m), "cross": np.zeros(m),
            "sigma": np.full(m, np.nan), "course": np.full(m, np.nan), "t": np.zeros(m),
        }  # fmt: skip
        # The tick's inputs no sensor of this run gives, built once (slices of these;
        # the controller only reads its inputs).
        self.blank: dict[str, npt.NDArray[Any]] = {
            "heading_deg": np.full(m, np.nan), "marker_rsu_id": np.full(m, -1, dtype=np.int64),
            "marker_odometer_m": np.full(m, np.nan), "marker_lead": np.zeros(m, dtype=np.bool_),
            "marker_distance_m": np.full(m, np.nan), "marker_zone_speed_kmh": np.full(m, np.nan),
            "marker_zone_length_m": np.full(m, np.nan), "gnss_valid": np.zeros(m, dtype=np.bool_),
            "gnss_lat_deg": np.full(m, np.nan), "gnss_lon_deg": np.full(m, np.nan),
            "gnss_sigma_m": np.full(m, np.nan), "gnss_course_deg": np.full(m, np.nan),
        }  # fmt: skip
        self.mk_id = np.full(m, -1, dtype=np.int64)
        self.mk_odo = np.full(m, np.nan)
        self.mk_lead = np.zeros(m, dtype=np.bool_)
        self.odo_prev = np.zeros(m)
        self.odo_now = np.zeros(m)
        cap = max(m * nr, 1)
        self.pair_v = np.zeros(cap, dtype=np.int64)
        self.pair_r = np.zeros(cap, dtype=np.int64)
        self.pair_rssi = np.zeros(cap)
        self.pair_dec = np.zeros(cap, dtype=np.bool_)
        self.fr = {name: np.zeros(cap, dtype=dt) for name, dt in ivu.FRAME_DTYPES.items()}
        self.best = np.full(m, np.nan)
        self.nframes = np.zeros(m, dtype=np.int64)
        self.o_limit = np.zeros(m)
        self.o_state = np.zeros(m, dtype=np.int8)
        self.o_est = np.zeros(m)
        self.o_dir = np.zeros(m, dtype=np.int8)
        self.hist = np.zeros(int(RANGING_MAX_M / RANGING_BIN_M) + 1, dtype=np.int64)
        self.ev = _Events()
        self.traced = bool(sh.trace_mask[ci["gid"]].any())
        self.tr: dict[str, list[npt.NDArray[Any]]] = {k: [] for k in TRACE_KEYS}
        self.record: dict[str, list[npt.NDArray[Any]]] | None = (
            {k: [] for k in FRAME_KEYS} if self.traced and sh.record_frames else None
        )
        self.active_ticks = np.zeros(sh.max_steps, dtype=np.bool_)
        self.lo = self.hi = self.n_done = self.pairs = self.skipped = 0
        self.cmd: Any = None

    # --- the tick ----------------------------------------------------------------------

    def run(self, progress: Callable[[float], None] | None = None) -> dict[str, Any]:
        """Every tick until the last vehicle has left (or the time is up)."""
        sh, dt = self.sh, self.sc.dt_s
        last = -1.0
        for k in range(1, sh.max_steps + 1):
            t = k * dt
            self._arrivals(t)
            if self.lo >= self.hi:
                if self.hi >= self.m:
                    break
                continue
            self.active_ticks[k - 1] = True
            if sh.oracle:
                limit, est, direction, state = self._oracle()
            else:
                limit, est, direction, state = self._control(k, t)
            self._post(t, limit, est, direction, state)
            if self.traced:
                self._trace(t, est, direction, state)
            if progress is not None and t / self.sc.max_time_s - last >= 0.01:
                last = t / self.sc.max_time_s
                progress(min(1.0, last))
            if self.hi >= self.m and self.n_done >= self.m:
                break
            self._compact()
        return self._result()

    def _arrivals(self, t: float) -> None:
        F, I, idm = self.F, self.I, self.sc.idm
        lo, hi = self.lo, self.hi
        new_hi = hi + int(np.searchsorted(F[K.F_SPAWN, hi:], t, side="right"))
        if new_hi > hi:
            new = np.arange(hi, new_hi)
            ld = I[K.I_LEADER, new]
            ldc = np.maximum(ld, 0)
            has = (ld >= 0) & (ld < hi) & (I[K.I_DONE, ldc] == 0)
            if has.any():
                li, ni = ld[has], new[has]
                gap = (F[K.F_X, li] - F[K.F_X, ni]) * F[K.F_DIR, ni] - F[K.F_LENGTH, li]
                jam = idm.jam_distance_m
                close = gap < jam + F[K.F_V, ni] * idm.time_headway_s
                # Inserted close behind its leader, a vehicle enters no faster than
                # the leader nor than the speed whose IDM safe gap fits, and, were
                # the leader's rear still within the jam distance of the entry,
                # that much behind the entry (a car 1.1 s behind a 16 m truck
                # once entered 0.4 m behind its rear and hit it).
                cn, cl = ni[close], li[close]
                room = np.maximum(gap[close] - jam, 0.0)
                F[K.F_V, cn] = np.minimum(
                    np.minimum(F[K.F_V, cn], F[K.F_V, cl]), room / idm.time_headway_s
                )
                F[K.F_X, cn] -= F[K.F_DIR, cn] * np.maximum(jam - gap[close], 0.0)
                F[K.F_XOLD, cn] = F[K.F_X, cn]
            self.ev.add(I[K.I_GID, new], t, F[K.F_X, new], "entered", 0)
            self.hi = hi = new_hi
        while lo < hi and I[K.I_DONE, lo] != 0:
            lo += 1
        self.lo = lo

    def _radio(self, k: int, t: float) -> int:
        """The links in range this tick, their frames; returns how many links."""
        sh, F, I, ch = self.sh, self.F, self.I, self.sc.channel
        beacon = np.flatnonzero(sh.beacons[k]).astype(np.int64)
        n_pairs, n_skip = self.k_pairs(
            self.lo, self.hi, F[K.F_X], I[K.I_DONE], beacon, sh.rsu_x, sh.ranges,
            self.pair_v, self.pair_r,
        )  # fmt: skip
        self.pairs += n_pairs
        self.skipped += n_skip
        self.k_links(
            n_pairs, self.pair_v, self.pair_r, F[K.F_X], I[K.I_LANE], I[K.I_GID], F[K.F_DIR],
            k, sh.base_seed, sh.tab_u0, sh.tab_du, sh.tab_scale, sh.tab_xtx, sh.tab_vals,
            sh.tab_npts, sh.site_field, sh.site_x0_m, sh.site_step_m, self.R,
            float(ch.shadowing_db), float(ch.decorrelation_m), sh.node_m, sh.fade_db_table,
            sh.block_std_db, float(ch.receiver_sd_db), self.rx_z, float(ch.detect_dbm),
            sh.per_lo_dbm, sh.per_step_db, sh.per_tab,
            self.pair_rssi, self.pair_dec,
        )  # fmt: skip
        if self.record is not None and n_pairs:
            self._record(t, n_pairs)
        return int(n_pairs)

    def _record(self, t: float, n_pairs: int) -> None:
        sh, F, I, rec = self.sh, self.F, self.I, self.record
        assert rec is not None
        pv_all = self.pair_v[:n_pairs]
        sel = np.flatnonzero(
            sh.trace_mask[I[K.I_GID, pv_all]] & np.isfinite(self.pair_rssi[:n_pairs])
        )
        if not sel.size:
            return
        pv = pv_all[sel]
        rec["time_s"].append(np.full(sel.size, t))
        rec["vehicle"].append(I[K.I_GID, pv].copy())
        rec["x_m"].append(F[K.F_X, pv].copy())
        rec["lane"].append(I[K.I_LANE, pv].copy())
        rec["direction"].append(F[K.F_DIR, pv].astype(np.int8))
        rec["rsu_id"].append(sh.rsu_ids[self.pair_r[sel]])
        rec["rssi_dbm"].append(self.pair_rssi[sel].copy())
        rec["decoded"].append(self.pair_dec[sel].copy())

    def _frames(self, n_pairs: int) -> Any:
        sh, fr = self.sh, self.fr
        self.best[self.lo : self.hi] = np.nan
        self.nframes[self.lo : self.hi] = 0
        count = self.k_frames(
            self.lo, n_pairs, self.pair_v, self.pair_r, self.pair_rssi, self.pair_dec,
            sh.rsu_ids, sh.zone_speed_kmh, sh.zone_length_m, sh.zone_offset_m,
            sh.marker_offset_m, sh.bearing_deg, sh.zone_lat_deg, sh.zone_lon_deg,
            fr["vehicle"], fr["rsu_id"], fr["rssi_dbm"], fr["decoded"], fr["zone_speed_kmh"],
            fr["zone_length_m"], fr["zone_offset_m"], fr["marker_offset_m"], fr["bearing_deg"],
            fr["zone_lat_deg"], fr["zone_lon_deg"], self.best, self.nframes,
        )  # fmt: skip
        cols = {name: a[:count] for name, a in fr.items() if name != "verified"}
        return ivu.Frames(verified=fr["decoded"][:count], **cols)

    def _sensors(self, k: int, t: float) -> dict[str, Any]:
        """Marker passes and GNSS fixes of the window's vehicles, as TickInputs fields."""
        sh, F, I, lo, hi = self.sh, self.F, self.I, self.lo, self.hi
        sl = slice(lo, hi)
        out: dict[str, Any] = {}
        if sh.marker_x.size:
            self.k_markers(
                lo, hi, k - 1, self.sc.dt_s, sh.base_seed, I[K.I_GID], F[K.F_XOLD], F[K.F_X],
                self.odo_prev, self.odo_now, I[K.I_LANE], F[K.F_DIR], I[K.I_DONE],
                sh.marker_x, sh.marker_ids, sh.marker_rate, sh.marker_range, sh.mtab_u0,
                sh.mtab_du, sh.mtab_scale, sh.mtab_vals, sh.mtab_npts, sh.marker_sigma,
                sh.marker_decorr, sh.marker_fade, float(self.sc.channel.detect_dbm),
                self.MS, self.MK, self.mk_id, self.mk_odo,
            )  # fmt: skip
            # The detector's keys are transmitters: their RSU, and whether each leads its group.
            key = self.mk_id[sl]
            has = key >= 0
            kk = np.maximum(key, 0)
            self.mk_id[sl] = np.where(has, sh.marker_rsu[kk], -1)
            self.mk_lead[sl] = has & sh.marker_lead[kk]
            out["marker_rsu_id"] = self.mk_id[sl]
            out["marker_odometer_m"] = self.mk_odo[sl]
            out["marker_lead"] = self.mk_lead[sl]
            out["marker_distance_m"] = np.where(has, sh.marker_distance[kk], np.nan)
            out["marker_zone_speed_kmh"] = np.where(has, sh.marker_zone_speed_kmh[kk], np.nan)
            out["marker_zone_length_m"] = np.where(has, sh.marker_zone_length_m[kk], np.nan)
        if self.sc.positioning == "gnss":
            g, gs = self.g_out, self.sc.gnss
            self.k_gnss(
                lo, hi, t, self.sc.dt_s, sh.base_seed, I[K.I_GID], F[K.F_XOLD], F[K.F_X],
                self.lane_y, F[K.F_V], F[K.F_DIR], I[K.I_DONE], self.G, gs.rate_hz, gs.white_m,
                gs.bias_m,
                gs.bias_tau_s, gs.multipath_per_min, gs.multipath_m, gs.multipath_s,
                gs.outage_share, sh.outage_lo, sh.outage_hi, gs.spoof_offset_m,
                gs.spoof_from_m, gs.spoof_drag_mps, gs.course_sd_deg,
                g["valid"], g["along"], g["cross"], g["sigma"], g["course"], g["t"],
            )  # fmt: skip
            sc = self.sc
            lat, lon = offset_array(
                sc.site_lat_deg, sc.site_lon_deg, sc.bearing_deg, g["along"][sl], -g["cross"][sl]
            )
            out.update(
                gnss_valid=g["valid"][sl],
                gnss_lat_deg=lat,
                gnss_lon_deg=lon,
                gnss_sigma_m=g["sigma"][sl],
                gnss_course_deg=(g["course"][sl] + sc.bearing_deg) % 360.0,
                gnss_time_s=g["t"][sl],
            )
        return out

    def _control(self, k: int, t: float) -> tuple[FloatArray, FloatArray, Any, Any]:
        F, lo, hi = self.F, self.lo, self.hi
        sl = slice(lo, hi)
        n_pairs = self._radio(k, t)
        frames = self._frames(n_pairs)
        self.odo_now[sl] = F[K.F_ODO, sl] * self.scale[sl]
        w = hi - lo
        extra = {name: a[:w] for name, a in self.blank.items()}
        extra.update(self._sensors(k, t))
        self.odo_prev[sl] = self.odo_now[sl]
        inputs = ivu.TickInputs.make(
            w,
            time_s=t,
            speed_mps=F[K.F_V, sl],
            odometer_m=self.odo_now[sl],
            exempt=self.exempt[sl],
            frames=frames,
            **extra,
        )
        assert self.state is not None
        sub = self.state.rows(lo, hi)
        _, cmd = ivu.step(sub, inputs, self.sh.params)
        self.cmd = cmd
        return cmd.limit_mps, cmd.distance_estimate_m, cmd.direction, cmd.state

    def _oracle(self) -> tuple[FloatArray, FloatArray, Any, Any]:
        sh, w = self.sh, self.hi - self.lo
        self.k_oracle(
            self.lo, self.hi, self.F, self.I, self.R, sh.zone_start, sh.zone_end,
            sh.zone_speed_mps, sh.oracle_plan_mps2, sh.oracle_lag_s, sh.release_mps,
            int(_MODE.BRAKING), int(_MODE.ZONE), int(_MODE.RELEASED),
            self.o_limit, self.o_state, self.o_est, self.o_dir,
        )  # fmt: skip
        self.nframes[self.lo : self.hi] = 0
        return self.o_limit[:w], self.o_est[:w], self.o_dir[:w], self.o_state[:w]

    def _post(self, t: float, limit: Any, est: Any, direction: Any, state: Any) -> None:
        sh, sc, F, I, idm = self.sh, self.sc, self.F, self.I, self.sc.idm
        got = self.nframes > 0
        self.k_post(
            self.lo, self.hi, t, sc.dt_s, F, I, self.R, self.zbits,
            np.asarray(limit, dtype=np.float64), np.asarray(est, dtype=np.float64),
            np.asarray(direction), np.asarray(state), got, got, sh.zone_start, sh.zone_end,
            sh.ranges, _LIMITING, sh.zone_speed_mps, float(idm.time_headway_s),
            float(idm.jam_distance_m), float(idm.comfortable_decel_mps2), float(idm.delta),
            float(sc.limiter_tau_s), float(paper.G_MPS2), LIMIT_AT_SPEED_MPS,
            BINDING_MARGIN_MPS, self.hist, RANGING_BIN_M,
        )  # fmt: skip
        self._events(t, direction)

    def _events(self, t: float, direction: Any) -> None:
        sh, F, I, R, ev, lo = self.sh, self.F, self.I, self.R, self.ev, self.lo
        nz = np.flatnonzero(I[K.I_EVBITS, lo : self.hi])
        if not nz.size:
            return
        s = lo + nz
        bits = I[K.I_EVBITS, s]
        gid = I[K.I_GID, s]
        xo = F[K.F_XOLD, s]
        rid = self.cmd.rsu_id if self.cmd is not None else np.full(self.hi - lo, -1)
        strongest = self.best

        # Most ticks raise one or two kinds of event: only those are picked out.
        present = int(np.bitwise_or.reduce(bits))

        def pick(bit: int) -> BoolArray:
            return np.asarray((bits & bit) != 0)

        target, tdist = I[K.I_TARGET, s], F[K.F_TDIST, s]
        # (bit, event, phase, its RSU and its value for the vehicles b), in phase order.
        kinds: tuple[tuple[int, str, int, Any, Any], ...] = (
            (K.EV_FIRST_FRAME, "first_frame", 1, lambda b: -1, lambda b: strongest[s[b]]),
            (K.EV_FIRST_DECODE, "first_decode", 2, lambda b: -1, lambda b: strongest[s[b]]),
            (K.EV_DIRECTION, "direction_decided", 3, lambda b: np.asarray(rid)[s[b] - lo],
             lambda b: np.asarray(direction)[s[b] - lo].astype(np.float64)),
            (K.EV_IVU_ZONE, "ivu_zone", 4, lambda b: sh.rsu_ids[target[b]], lambda b: tdist[b]),
            (K.EV_FALSE_BRAKING, "false_braking", 5, lambda b: -1,
             lambda b: mps_to_kmh(F[K.F_VOLD, s[b]])),
            (K.EV_TRIGGER, "trigger", 6, lambda b: sh.rsu_ids[target[b]], lambda b: tdist[b]),
            (K.EV_RELEASED, "released", 7, lambda b: -1,
             lambda b: mps_to_kmh(F[K.F_LIMIT, s[b]])),
        )  # fmt: skip
        for bit, name, phase, rsu_of, value_of in kinds:
            if present & bit:
                b = pick(bit)
                ev.add(gid[b], t, xo[b], name, phase, rsu_of(b), value_of(b))
        zone_phase = 8
        if present & K.EV_ZONE:
            zsl = s[pick(K.EV_ZONE)]
            for r in range(sh.rsu_x.shape[0]):
                zb = self.zbits[r, zsl]
                e = (zb & K.ZB_ENTERED) != 0
                ev.add(I[K.I_GID, zsl[e]], t, F[K.F_XOLD, zsl[e]], "zone_entered",
                       zone_phase + 2 * r, int(sh.rsu_ids[r]),
                       mps_to_kmh(R[K.R_ZONE_V, r, zsl[e]]))  # fmt: skip
                e = (zb & K.ZB_LEFT) != 0
                ev.add(I[K.I_GID, zsl[e]], t, F[K.F_XOLD, zsl[e]], "zone_left",
                       zone_phase + 2 * r + 1, int(sh.rsu_ids[r]))  # fmt: skip
        if present & K.EV_EXITED:
            b = pick(K.EV_EXITED)
            self.n_done += int(b.sum())
            ev.add(gid[b], t, F[K.F_X, s[b]], "exited", zone_phase + 2 * sh.rsu_x.shape[0], -1,
                   mps_to_kmh(F[K.F_LIMIT, s[b]]))  # fmt: skip

    def _trace(self, t: float, est: Any, direction: Any, state: Any) -> None:
        sh, F, I, lo, tr = self.sh, self.F, self.I, self.lo, self.tr
        sel = lo + np.flatnonzero(
            sh.trace_mask[I[K.I_GID, lo : self.hi]] & (I[K.I_DONE, lo : self.hi] == 0)
        )
        if not sel.size:
            return
        j = sel - lo
        nan = np.full(sel.size, np.nan)
        tr["time_s"].append(np.full(sel.size, t))
        tr["vehicle"].append(I[K.I_GID, sel].copy())
        tr["x_m"].append(F[K.F_XOLD, sel].copy())
        tr["speed_mps"].append(F[K.F_VOLD, sel].copy())
        tr["accel_mps2"].append(F[K.F_AOLD, sel].copy())
        tr["limit_mps"].append(F[K.F_LIMIT, sel].copy())
        tr["rssi_dbm"].append(self.best[sel].copy())
        tr["frames"].append(self.nframes[sel].copy())
        tr["distance_estimate_m"].append(np.asarray(est, dtype=np.float64)[j].copy())
        tr["true_distance_m"].append(F[K.F_TDIST, sel].copy())
        tr["direction"].append(np.asarray(direction)[j].astype(np.int8))
        tr["state"].append(np.asarray(state)[j].astype(np.int16))
        tr["odometer_m"].append(self.odo_now[sel].copy())
        cmd = self.cmd
        if cmd is not None and self.state is not None:
            tr["tracked_rsu_id"].append(np.asarray(cmd.rsu_id)[j].astype(np.int64))
            tr["distance_sigma_m"].append(np.asarray(cmd.distance_sigma_m)[j].copy())
            zl, w = self.state.binding(sel)
            tr["ivu_zone_low_m"].append(zl - self.odo_now[sel])
            tr["ivu_weight"].append(w)
            tr["alarm"].append(np.asarray(cmd.alarm)[j].copy())
        else:
            tr["tracked_rsu_id"].append(np.full(sel.size, -1, dtype=np.int64))
            for key in ("distance_sigma_m", "ivu_zone_low_m", "ivu_weight"):
                tr[key].append(nan)
            tr["alarm"].append(np.zeros(sel.size, dtype=np.bool_))
        back = self.mk_odo[sel] - self.odo_now[sel]
        tr["marker_fix"].append(back)
        tr["marker_rsu"].append(self.mk_id[sel].copy())
        # (After the tick's dynamics, F_XOLD is where the vehicle was at the controller.)
        tr["marker_x_m"].append(F[K.F_XOLD, sel] + back / self.scale[sel] * F[K.F_DIR, sel])
        tr["marker_lead"].append(self.mk_lead[sel].copy())
        g = self.g_out
        err = np.where(g["valid"][sel], g["along"][sel] - F[K.F_X, sel], np.nan) * F[K.F_DIR, sel]
        tr["gnss_error_m"].append(err if self.sc.positioning == "gnss" else nan)

    def _compact(self) -> None:
        """Keep the window dense: move the vehicles that left to its front."""
        lo, hi = self.lo, self.hi
        done_in = self.n_done - lo
        if done_in < max(_COMPACT_MIN, (hi - lo) // 4):
            return
        sl = slice(lo, hi)
        d_w = self.I[K.I_DONE, sl] != 0
        order = lo + np.concatenate([np.flatnonzero(d_w), np.flatnonzero(~d_w)])
        for a in (self.F, self.I, self.G):
            a[:, sl] = a[:, order]
        for a3 in (self.R, self.MS, self.zbits[None]):
            a3[..., sl] = a3[..., order]
        rows1: tuple[Any, ...] = (
            self.exempt,
            self.scale,
            self.rx_z,
            self.lane_y,
            self.odo_prev,
            self.odo_now,
            self.best,
        )
        rows1 += (self.nframes, self.mk_id, self.mk_odo, self.mk_lead, *self.g_out.values())
        for a1 in rows1:
            a1[sl] = a1[order]
        self.MK[sl] = self.MK[order]
        if self.state is not None:
            self.state.permute(lo, hi, order)
        new_slot = np.arange(self.m)
        new_slot[order] = np.arange(lo, hi)
        ldr = self.I[K.I_LEADER]
        has_l = ldr >= 0
        ldr[has_l] = new_slot[ldr[has_l]]
        self.lo = lo + done_in

    def _result(self) -> dict[str, Any]:
        F, I, R = self.F, self.I, self.R
        still = I[K.I_DONE] == 0
        F[K.F_FINAL_LIMIT, still] = F[K.F_LIMIT, still]
        F[K.F_FINAL_SPEED, still] = F[K.F_V, still]
        I[K.I_FINAL_STATE, still] = -1

        def cat(cols: dict[str, list[npt.NDArray[Any]]]) -> dict[str, npt.NDArray[Any]]:
            return {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in cols.items()}

        return {
            "gid": I[K.I_GID].copy(),
            "F": {
                name: F[row].copy()
                for name, row in (
                    ("exit_s", K.F_EXIT_S),
                    ("final_limit", K.F_FINAL_LIMIT),
                    ("final_speed", K.F_FINAL_SPEED),
                    ("peak_decel", K.F_PEAK_DECEL),
                    ("peak_demand", K.F_PEAK_DEMAND),
                    ("peak_jerk", K.F_PEAK_JERK),
                    ("limit", K.F_LIMIT),
                )
            },
            "I": {
                "final_state": I[K.I_FINAL_STATE].copy(),
                "false_brakings": I[K.I_FALSE_BRAKINGS].copy(),
                "collided": I[K.I_COLLIDED] != 0,
                "done": I[K.I_DONE] != 0,
                "active": np.arange(self.m) < self.hi,
            },
            "R": {
                name: R[row].T.copy()
                for name, row in (
                    ("zone_v", K.R_ZONE_V),
                    ("zone_vmax", K.R_ZONE_VMAX),
                    ("zone_t", K.R_ZONE_T),
                    ("trig_x", K.R_TRIG_X),
                    ("trig_v", K.R_TRIG_V),
                    ("ivu_err", K.R_IVU_ERR),
                )
            },
            "hist": self.hist,
            "events": self.ev.arrays(),
            "traces": cat(self.tr) if self.traced else None,
            "frames": cat(self.record) if self.record is not None else None,
            "pairs": self.pairs,
            "skipped": self.skipped,
            "active_ticks": self.active_ticks,
        }
