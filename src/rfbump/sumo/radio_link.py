"""Every RSU's beacon at SUMO's vehicle positions, with the simulator's own radio kernels.

Each RSU is a :class:`rfbump.sim.scenario.RsuSpec` (its transmitter and
payload) in the simulator's road frame: x along the road, y lateral
(positive to the left of the forward direction). On the generated road
SUMO's network coordinates *are* that frame (see
:mod:`rfbump.sumo.network`); on a user's network a frame is set at the RSU
(origin and heading) and positions are rotated into it
(:func:`rfbump.sumo.kernels.observe` does that). A tick's frames are the
simulator's tick (:mod:`rfbump.sim.chunk`, ``_radio`` and ``_frames``),
computed by the very kernels the simulator runs:
:func:`rfbump.sim.kernels.select_pairs` (the links within each RSU's radio
range, :func:`rfbump.radio.channel.radio_range_m`),
:func:`rfbump.sim.kernels.links`, the received power

.. math::
    P = \\bar P_r(x, \\mathrm{lane}) + S_{site}(x) + S_i(x) + F - B + O_i
    \\quad [\\mathrm{dBm}]

(the median from each RSU's :class:`rfbump.radio.channel.LinkTable` per
lane, the site's fixed shadowing, the vehicle's own Gudmundson shadowing
advanced by the distance it moved, fading, the 3GPP highway model's vehicle
blockage, the receiver's offset; whether the frame is detected and decoded),
every draw keyed by (seed, vehicle, RSU, tick or place) as in the simulator,
and :func:`rfbump.sim.kernels.frames_of`, which lays every detected frame
out as the controller's flat list (:class:`rfbump.ivu.controller.Frames`,
sorted by row) with its RSU's payload: zone speed, length and offset. The
controller gets every frame heard, as in the simulator; the marker distance,
bearing and the zone start's latitude and longitude are not announced (NaN):
the co-simulation positions by RSSI only. Beacons go out at
``beacon_rate_hz`` with a random phase per RSU, at most one per tick.

Lanes: on the generated road every vehicle is on a lane centre of the
simulator scenario (SUMO changes lanes in one step), so the link table is
exact there. On a user's network the table has the RSU edge's lane centres
plus a lateral grid every :data:`USER_GRID_M` metres over :data:`USER_SPAN_M`
on either side; a vehicle elsewhere (another road) takes the nearest line,
at most half a grid step off (vehicles farther than the span take the
outermost line).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from rfbump.errors import ParameterError
from rfbump.ivu.controller import FRAME_DTYPES, Frames
from rfbump.radio.channel import ChannelParams, blockage_std_db, link_table, radio_range_m
from rfbump.radio.fading import fading_db_quantile
from rfbump.sim import draws
from rfbump.sim import kernels as sk
from rfbump.sumo import kernels as kn

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

# PER lookup step [dB] and the tables' reach beyond the road [m]: the
# simulator's engine uses the same (rfbump.sim.engine, _PER_STEP_DB and
# _TABLE_MARGIN_M; a test keeps them equal).
PER_STEP_DB = 0.01
TABLE_MARGIN_M = 50.0
USER_GRID_M = 1.0
USER_SPAN_M = 40.0


def fade_db_table(channel: ChannelParams) -> FloatArray:
    """The fading's quantile table in dB, as the engine draws it (one entry: no fading)."""
    if channel.fading.model == "none":
        return np.zeros(1)
    return draws.quantile_table(lambda u: fading_db_quantile(channel.fading, u))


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
    seed
        Seed of every keyed draw (shadowing, fading, blockage, decoding,
        the receivers' offsets), in ``[0, 2^63)``.
    x_range_m
        ``(lo, hi)``: the road-frame x the link tables cover [m] (beyond
        them a link takes the table's end value).
    site
        The site's fixed shadowing ``(field, x0_m, step_m)`` as
        :func:`rfbump.sim.engine.site_field` gives it (shape ``(r, l,
        nodes)``), on these ``lanes_y_m``; ``None``: none.
    """

    def __init__(
        self,
        specs: list[Any],
        channel: ChannelParams,
        capacity: int,
        lanes_y_m: FloatArray,
        phases_s: list[float],
        seed: int,
        x_range_m: tuple[float, float],
        site: tuple[FloatArray, float, float] | None = None,
    ) -> None:
        ch = channel
        nr = len(specs)
        if not 1 <= nr <= 62:
            raise ParameterError("RSUs", nr, "1 to 62 in one co-simulation")
        if not 0 <= seed < 2**63:
            raise ParameterError("seed", seed, "[0, 2^63)")
        self.specs = specs
        self.channel = ch
        self.seed = int(seed)
        self.lanes_y_m = np.asarray(lanes_y_m, dtype=np.float64)
        self.phases_s = list(phases_s)
        self.ranges = np.array([radio_range_m(ch, s.tx) if s.enabled else 0.0 for s in specs])
        self.rsu_x = np.array([s.tx.x_m for s in specs])
        lo, hi = x_range_m
        tables = [link_table(ch, s.tx, self.lanes_y_m, lo, hi) for s in specs]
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
        self.fade_db = fade_db_table(ch)
        if site is None:
            site = (np.zeros((nr, self.lanes_y_m.size, 1)), 0.0, 1.0)
        self.site_field = np.ascontiguousarray(site[0], dtype=np.float64)
        self.site_x0_m, self.site_step_m = float(site[1]), float(site[2])
        if self.site_field.shape[:2] != (nr, self.lanes_y_m.size):
            raise ParameterError(
                "site field", self.site_field.shape, f"({nr}, {self.lanes_y_m.size}, nodes)"
            )
        from rfbump.sim.engine import shadow_node_m

        self.node_m = shadow_node_m(ch.decorrelation_m)
        self.rsu_ids = np.array([s.rsu_id for s in specs], dtype=np.int64)
        self.zone_speed_kmh = np.array([float(s.zone_speed_kmh) for s in specs])
        self.zone_length_m = np.array([float(s.zone_length_m) for s in specs])
        self.zone_offset_m = np.array([float(s.payload_offset_m) for s in specs])
        # Positioning by RSSI only: no marker, bearing or place announced.
        self.marker_offset_m = np.full(nr, np.nan)
        self.bearing_deg = np.full(nr, np.nan)
        self.zone_lat_deg = np.full(nr, np.nan)
        self.zone_lon_deg = np.full(nr, np.nan)
        self._beacon_sets: dict[int, IntArray] = {}
        self._rate_hz = float(ch.beacon_rate_hz)
        self._phases = np.array(self.phases_s, dtype=np.float64)
        self._enabled = np.array([bool(s.enabled) for s in specs], dtype=np.bool_)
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
        R[sk.R_SH_K] = np.nan
        R[:, :, :old] = self.R
        self.R = R
        m = max(capacity * nr, 1)
        self.pair_v = np.zeros(m, dtype=np.int64)
        self.pair_r = np.zeros(m, dtype=np.int64)
        self.pair_rssi = np.zeros(m)
        self.pair_dec = np.zeros(m, dtype=np.bool_)
        self.fr = {name: np.zeros(m, dtype=dt) for name, dt in FRAME_DTYPES.items()}
        self.best = np.full(capacity, np.nan)
        self.count = np.zeros(capacity, dtype=np.int64)
        self.capacity = capacity

    def reset_row(self, row: int) -> None:
        """A newly assigned row starts with fresh shadowing (its draws are its vehicle's)."""
        self.R[:, :, row] = 0.0
        self.R[sk.R_SH_K, :, row] = np.nan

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

    def bind(
        self,
        x_m: FloatArray,
        absent: IntArray,
        lane: IntArray,
        vehicle_key: IntArray,
        direction: FloatArray,
    ) -> None:
        """Bind the row arrays :meth:`receive` reads, shapes ``(capacity,)``.

        ``x_m`` (road frame [m]), ``absent`` (nonzero: no vehicle in the row
        this tick), ``lane`` (index into ``lanes_y_m``), ``vehicle_key`` (the
        vehicle's number that keys its draws) and ``direction`` (+1 the
        forward carriageway, -1 the other). The kernels' argument lists are
        built once here instead of every tick; bind again after any of these
        arrays (or this object's, on :meth:`resize`) is replaced.
        """
        ch = self.channel
        # Each row's receiver offset, drawn from its vehicle's key on every receive().
        self._vehicle_key = vehicle_key
        self.receiver_z = np.zeros(self.capacity)
        self._select: tuple[Any, ...] = (0, self.capacity, x_m, absent)
        self._select_tail: tuple[Any, ...] = (self.rsu_x, self.ranges, self.pair_v, self.pair_r)
        self._links_head: tuple[Any, ...] = (self.pair_v, self.pair_r, x_m, lane, vehicle_key,
                                             direction)  # fmt: skip
        self._links_tail: tuple[Any, ...] = (
            self.seed, self.tab_u0, self.tab_du, self.tab_scale, self.tab_xtx, self.tab_vals,
            self.tab_npts, self.site_field, self.site_x0_m, self.site_step_m, self.R,
            float(ch.shadowing_db), float(ch.decorrelation_m), self.node_m, self.fade_db,
            self.block_std_db, float(ch.receiver_sd_db), self.receiver_z, float(ch.detect_dbm),
            self.per_lo_dbm, PER_STEP_DB, self.per_tab, self.pair_rssi, self.pair_dec,
        )  # fmt: skip
        fr = self.fr
        self._frames_tail: tuple[Any, ...] = (
            self.pair_v, self.pair_r, self.pair_rssi, self.pair_dec, self.rsu_ids,
            self.zone_speed_kmh, self.zone_length_m, self.zone_offset_m, self.marker_offset_m,
            self.bearing_deg, self.zone_lat_deg, self.zone_lon_deg,
            fr["vehicle"], fr["rsu_id"], fr["rssi_dbm"], fr["decoded"], fr["zone_speed_kmh"],
            fr["zone_length_m"], fr["zone_offset_m"], fr["marker_offset_m"], fr["bearing_deg"],
            fr["zone_lat_deg"], fr["zone_lon_deg"], self.best, self.count,
        )  # fmt: skip
        self._bound_capacity = self.capacity

    def compile(self) -> None:
        """Compile (or load from Numba's cache) the radio's kernels: no row, no draw, no change."""
        if self._bound_capacity != self.capacity:
            raise ParameterError("RadioLinks binding", "stale", "bind() again after resize()")
        links: Any = sk.links
        links(0, *self._links_head, 0, *self._links_tail)
        self.receive(np.zeros(0, dtype=np.int64), 0)

    def receive(self, beacon: IntArray, tick: int) -> tuple[Frames, int]:
        """The frames of the tick numbered ``tick`` from the RSUs in ``beacon``, and the links.

        Returns the controller's frames (views of this object's buffers, valid
        until the next call; ``verified`` is ``decoded``: nothing here forges
        a signature) and the number of links computed. Also per row:
        :attr:`count` (frames) and :attr:`best` (the strongest RSSI, NaN:
        none).
        """
        if self._bound_capacity != self.capacity:
            raise ParameterError("RadioLinks binding", "stale", "bind() again after resize()")
        select_pairs: Any = sk.select_pairs  # (argument lists bound in bind())
        links: Any = sk.links
        frames_of: Any = sk.frames_of
        n_pairs, _ = select_pairs(*self._select, beacon, *self._select_tail)
        self.best.fill(np.nan)
        self.count.fill(0)
        if n_pairs:
            self.receiver_z[:] = sk.receiver_z(self.seed, self._vehicle_key)
            links(n_pairs, *self._links_head, tick, *self._links_tail)
        m = int(frames_of(0, n_pairs, *self._frames_tail))
        fr = self.fr
        cols = {name: a[:m] for name, a in fr.items() if name != "verified"}
        return Frames(verified=fr["decoded"][:m], **cols), int(n_pairs)


def user_lanes_y_m(lane_centres_y_m: list[float]) -> FloatArray:
    """Lateral lines of a user network's link table [m]: the lane centres and a grid.

    The grid runs every :data:`USER_GRID_M` from :data:`USER_SPAN_M` right of
    the rightmost centre to as far left of the leftmost, so that any lateral
    position within the span is at most half a grid step from a line.
    """
    c = np.asarray(lane_centres_y_m, dtype=np.float64)
    grid = np.arange(c.min() - USER_SPAN_M, c.max() + USER_SPAN_M + 1e-9, USER_GRID_M)
    return np.asarray(np.unique(np.concatenate([c, grid])), dtype=np.float64)
