"""RSSI of every RSU's beacon at SUMO's vehicle positions, with the simulator's own kernels.

Each RSU is a :class:`rfbump.sim.scenario.RsuSpec` (its transmitter and
payload) in the simulator's road frame: x along the road, y lateral
(positive to the left of the forward direction). On the generated road
SUMO's network coordinates *are* that frame (see
:mod:`rfbump.sumo.network`); on a user's network a frame is set at the RSU
(origin and heading) and positions are rotated into it
(:func:`rfbump.sumo.kernels.observe` does that). The received power is the
simulator's tick (:func:`rfbump.sim.engine.run`, step 2), computed by the
very kernels the simulator runs, :func:`rfbump.sim.kernels.select_pairs`
(the links within each RSU's radio range,
:func:`rfbump.radio.channel.radio_range_m`) and
:func:`rfbump.sim.kernels.channel`:

.. math::
    P_{rx} = \\bar P_{rx}(x, \\mathrm{lane}) + S - B + F \\quad [\\mathrm{dBm}]

with the median from each RSU's :class:`rfbump.radio.channel.LinkTable`
(:func:`rfbump.radio.channel.link_table`, per lane), a Gudmundson-correlated
shadowing :math:`S` per (vehicle, RSU) advanced by the distance moved along
the road, the 3GPP highway model's vehicle blockage :math:`B` and a fresh
small-scale fading :math:`F` per frame. A frame is received when
:math:`P_{rx}` is above the detection level and decoded with probability
:math:`1 - \\mathrm{PER}(P_{rx})`; each vehicle keeps one frame per tick
(the RSU its IVU tracks, else the strongest, one it ignores last). Beacons go
out at ``beacon_rate_hz`` with a random phase per RSU, at most one per tick.

Lanes: on the generated road every vehicle is on a lane centre of the
simulator scenario (SUMO changes lanes in one step), so the table is exact
there. On a user's network the table has the RSU edge's lane centres plus a
lateral grid every :data:`USER_GRID_M` metres over :data:`USER_SPAN_M` on
either side; a vehicle elsewhere (another road) takes the nearest line, at
most half a grid step off (vehicles farther than the span take the outermost
line).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from rfbump.errors import ParameterError
from rfbump.radio.channel import ChannelParams, blockage_std_db, link_table, radio_range_m
from rfbump.radio.fading import rician_k_linear, rician_los_scatter
from rfbump.sim import kernels as sk
from rfbump.sumo import kernels as kn

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

# PER lookup step [dB] and the table's reach beyond the links' range [m]: the
# simulator's engine uses the same.
PER_STEP_DB = 0.01
TABLE_MARGIN_M = 50.0
USER_GRID_M = 1.0
USER_SPAN_M = 40.0


class RadioLinks:
    """Per-tick beacon reception from every RSU for a pool of vehicle rows.

    Parameters
    ----------
    specs
        The RSUs (:class:`rfbump.sim.scenario.RsuSpec`), in the road frame.
    channel
        Channel model (path loss, shadowing, blockage, fading, frame errors).
    capacity
        Number of vehicle rows (grows with :meth:`resize`).
    lanes_y_m
        Lateral positions the link table is computed for [m], sorted, shape (l,).
    phases_s
        Beacon phase of each RSU [s], in ``[0, 1 / beacon_rate_hz)``.
    """

    def __init__(
        self,
        specs: list[Any],
        channel: ChannelParams,
        capacity: int,
        lanes_y_m: FloatArray,
        phases_s: list[float],
    ) -> None:
        ch = channel
        self.specs = specs
        self.channel = ch
        self.lanes_y_m = np.asarray(lanes_y_m, dtype=np.float64)
        self.phases_s = list(phases_s)
        self.enabled = [bool(s.enabled) for s in specs]
        self.ranges = np.array([radio_range_m(ch, s.tx) if s.enabled else 0.0 for s in specs])
        self.rsu_x = np.array([s.tx.x_m for s in specs])
        # Links are computed within radio range only (select_pairs), so the
        # table need not reach farther.
        lo = float(np.min(self.rsu_x - self.ranges)) - TABLE_MARGIN_M
        hi = float(np.max(self.rsu_x + self.ranges)) + TABLE_MARGIN_M
        tables = [link_table(ch, s.tx, self.lanes_y_m, lo, hi) for s in specs]
        nr = len(specs)
        self.tab_npts = np.array([tb.values.shape[1] for tb in tables], dtype=np.int64)
        self.tab_vals = np.zeros((nr, self.lanes_y_m.size, int(self.tab_npts.max()), 3))
        for i, tb in enumerate(tables):
            self.tab_vals[i, :, : tb.values.shape[1]] = tb.values
        self.tab_u0 = np.array([tb.u0 for tb in tables])
        self.tab_du = np.array([tb.du for tb in tables])
        self.tab_scale = np.array([tb.scale_m for tb in tables])
        self.tab_xtx = np.array([tb.x_tx_m for tb in tables])
        self.per_lo_dbm = ch.detect_dbm - 1.0
        grid = self.per_lo_dbm + PER_STEP_DB * np.arange(
            int(np.ceil((ch.frame.sensitivity_dbm + 31.0 - self.per_lo_dbm) / PER_STEP_DB)) + 1
        )
        self.per_tab = np.asarray(ch.frame.per(grid.astype(np.float64)), dtype=np.float64)
        self.block_std_db = blockage_std_db(ch)
        self.sigma_db = float(ch.shadowing_db)
        if ch.fading.model == "none":
            self.fade_kind = sk.FADE_NONE
        elif ch.fading.model == "nakagami":
            self.fade_kind = sk.FADE_GAIN
        else:
            self.fade_kind = sk.FADE_RICIAN
        self.fade_los, self.fade_scatter = rician_los_scatter(rician_k_linear(ch.fading))
        # Rows of the per-link draws (one Generator call each per tick).
        rows = 0
        self.row_shadow = self.row_fade = self.row_block_z = -1
        if self.sigma_db > 0.0:
            self.row_shadow, rows = rows, rows + 1
        if self.fade_kind == sk.FADE_RICIAN:
            self.row_fade, rows = rows, rows + 2
        if self.block_std_db > 0.0:
            self.row_block_z, rows = rows, rows + 1
        self.n_normal_rows = rows
        self.row_block_u = 1 if self.block_std_db > 0.0 else -1
        self.n_uniform_rows = 2 if self.block_std_db > 0.0 else 1
        self.rsu_ids = np.array([s.rsu_id for s in specs], dtype=np.int64)
        self.rsu_cw = np.array([int(s.carriageway) for s in specs], dtype=np.int64)
        self.zone_speed_kmh = np.array([float(s.zone_speed_kmh) for s in specs])
        self.zone_length_m = np.array([float(s.zone_length_m) for s in specs])
        self.zone_offset_m = np.array([float(s.payload_offset_m) for s in specs])
        self._beacon_sets: dict[int, IntArray] = {}
        if nr > 62:
            raise ParameterError("RSUs", nr, "at most 62 in one co-simulation")
        self._rate_hz = float(ch.beacon_rate_hz)
        self._phases = np.array(self.phases_s, dtype=np.float64)
        self._enabled = np.array(self.enabled, dtype=np.bool_)
        self._empty = np.zeros(0)
        self.R = np.zeros((sk.R_ROWS, nr, 0))
        self.capacity = 0
        self._bound_capacity = -1
        self.resize(capacity)

    def resize(self, capacity: int) -> None:
        """Grow to ``capacity`` rows (new rows start with fresh shadowing)."""
        old = self.capacity
        if capacity <= old:
            return
        nr = len(self.specs)
        R = np.zeros((sk.R_ROWS, nr, capacity))
        R[sk.R_SHADOW_X] = np.nan
        R[:, :, :old] = self.R
        self.R = R
        self.score = np.zeros(capacity)
        self.best_r = np.zeros(capacity, dtype=np.int64)
        self.top_r = np.zeros((capacity, 2), dtype=np.int64)
        self.top_rx = np.zeros((capacity, 2))
        self.pair_v = np.zeros(max(capacity * nr, 1), dtype=np.int64)
        self.pair_r = np.zeros(max(capacity * nr, 1), dtype=np.int64)
        self.capacity = capacity

    def reset_row(self, row: int) -> None:
        """A newly assigned row starts with fresh shadowing."""
        self.R[sk.R_SHADOW, :, row] = 0.0
        self.R[sk.R_SHADOW_X, :, row] = np.nan

    def beacons(self, time_s: float, dt_s: float) -> IntArray:
        """The RSUs that send a beacon in the tick ending at ``time_s``.

        :func:`rfbump.sumo.kernels.beacon_mask` finds them; the array of each
        set of RSUs is made once and returned again (do not write to it).
        """
        mask = kn.beacon_mask(time_s, dt_s, self._rate_hz, self._phases, self._enabled)
        got = self._beacon_sets.get(mask)
        if got is None:
            due = [r for r in range(len(self.specs)) if mask >> r & 1]
            got = self._beacon_sets[mask] = np.array(due, dtype=np.int64)
        return got

    def receive(
        self,
        beacon: IntArray,
        x_m: FloatArray,
        absent: IntArray,
        lane: IntArray,
        direction: IntArray,
        tracked: IntArray,
        mode: npt.NDArray[Any],
        tracking_tab: BoolArray,
        ignoring_tab: BoolArray,
        rng: np.random.Generator,
        out: tuple[Any, ...],
    ) -> int:
        """One tick's frames at the present rows; the one each keeps goes to ``out``.

        ``x_m`` (road frame [m]), ``absent`` (nonzero: no vehicle there this
        tick), ``lane`` (index into ``lanes_y_m``) and ``direction`` (+1 the
        forward carriageway, -1 the other), shapes ``(capacity,)``;
        ``tracked``/``mode`` the controller's state. ``out`` is
        ``(got, rssi_dbm, decoded, zone_speed_kmh, zone_length_m,
        zone_offset_m, rsu_id, served_direction, rssi2_dbm, rsu2_id,
        zone_speed2_kmh, zone_length2_m, zone_offset2_m)``, arrays of shape
        ``(capacity,)`` filled for every row (the last five: the tick's second
        frame, :attr:`rfbump.ivu.controller.TickInputs.rssi2_dbm`). Returns the
        number of links computed.
        """
        self.bind(x_m, absent, lane, direction, tracked, mode, tracking_tab, ignoring_tab, out)
        return self.receive_bound(beacon, rng)

    def bind(
        self,
        x_m: FloatArray,
        absent: IntArray,
        lane: IntArray,
        direction: IntArray,
        tracked: IntArray,
        mode: npt.NDArray[Any],
        tracking_tab: BoolArray,
        ignoring_tab: BoolArray,
        out: tuple[Any, ...],
    ) -> None:
        """Bind the row arrays of :meth:`receive` for :meth:`receive_bound`.

        The kernels' argument lists are built once here instead of every
        tick; bind again after any of these arrays (or this object's, on
        :meth:`resize`) is replaced.
        """
        ch = self.channel
        self._select: tuple[Any, ...] = (0, self.capacity, x_m, absent)
        self._select_tail: tuple[Any, ...] = (self.rsu_x, self.ranges, self.pair_v, self.pair_r)
        self._head: tuple[Any, ...] = (0, self.capacity)
        self._links: tuple[Any, ...] = (
            self.pair_v,
            self.pair_r,
            x_m,
            lane,
            self.tab_u0,
            self.tab_du,
            self.tab_scale,
            self.tab_xtx,
            self.tab_vals,
            self.tab_npts,
            self.R,
            self.sigma_db,
            float(ch.decorrelation_m),
        )
        self._fading: tuple[Any, ...] = (
            self.row_shadow,
            self.fade_kind,
            self.row_fade,
            self.fade_los,
            self.fade_scatter,
        )
        self._tail: tuple[Any, ...] = (
            self.block_std_db,
            self.row_block_z,
            self.row_block_u,
            float(ch.detect_dbm),
            self.per_lo_dbm,
            PER_STEP_DB,
            self.per_tab,
            tracked,
            mode,
            tracking_tab,
            ignoring_tab,
            self.rsu_ids,
            self.zone_speed_kmh,
            self.zone_length_m,
            self.zone_offset_m,
            self.rsu_cw,
            direction,
            self.score,
            self.best_r,
            *out[:8],
            self.top_r,
            self.top_rx,
            *out[8:],
        )
        self._gamma_m = float(ch.fading.nakagami_m)
        self._bound_capacity = self.capacity

    def receive_bound(self, beacon: IntArray, rng: np.random.Generator) -> int:
        """:meth:`receive` on the arrays given to :meth:`bind` (same draws, same results)."""
        if self._bound_capacity != self.capacity:
            raise ParameterError("RadioLinks binding", "stale", "bind() again after resize()")
        select_pairs: Any = sk.select_pairs  # (argument lists bound in bind())
        channel: Any = sk.channel
        n_pairs, _ = select_pairs(*self._select, beacon, *self._select_tail)
        normals = rng.standard_normal((self.n_normal_rows, n_pairs))
        uniforms = rng.random((self.n_uniform_rows, n_pairs))
        m = self._gamma_m
        gain = self.fade_kind == sk.FADE_GAIN
        fade_gain = rng.gamma(m, 1.0 / m, n_pairs) if gain else self._empty
        channel(
            *self._head, n_pairs, *self._links, normals, uniforms, *self._fading, fade_gain,
            *self._tail,
        )  # fmt: skip
        return int(n_pairs)


def user_lanes_y_m(lane_centres_y_m: list[float]) -> FloatArray:
    """Lateral lines of a user network's link table [m]: the lane centres and a grid.

    The grid runs every :data:`USER_GRID_M` from :data:`USER_SPAN_M` right of
    the rightmost centre to as far left of the leftmost, so that any lateral
    position within the span is at most half a grid step from a line.
    """
    c = np.asarray(lane_centres_y_m, dtype=np.float64)
    grid = np.arange(c.min() - USER_SPAN_M, c.max() + USER_SPAN_M + 1e-9, USER_GRID_M)
    return np.asarray(np.unique(np.concatenate([c, grid])), dtype=np.float64)
