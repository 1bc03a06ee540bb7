"""The co-simulation's coupling: what its fused kernels derive from SUMO, and the radio."""

from __future__ import annotations

import importlib.util
import math
import pathlib
from dataclasses import replace

import numpy as np
import pytest

from rfbump.errors import ParameterError
from rfbump.ivu.controller import Frames, IvuMode, IvuParams, TickInputs, init_state, step
from rfbump.ivu.kernel import VF_LAST_T, VI_SLOT
from rfbump.radio.channel import ChannelParams, Transmitter, mean_rx_power_dbm
from rfbump.radio.fading import FadingParams
from rfbump.sim.scenario import RsuSpec
from rfbump.sumo import kernels as kn
from rfbump.sumo.ivu_pool import IvuPool
from rfbump.sumo.radio_link import USER_GRID_M, RadioLinks, user_lanes_y_m

HAVE_LIBSUMO = importlib.util.find_spec("libsumo") is not None
needs_libsumo = pytest.mark.skipif(
    not HAVE_LIBSUMO, reason="SKIPPED LOUDLY: libsumo is not installed (pip install 'rfbump[sumo]')"
)


def _links(
    capacity: int = 8,
    lanes: tuple[float, ...] = (-5.25, -1.75),
    channel: ChannelParams | None = None,
    seed: int = 11,
) -> RadioLinks:
    spec = RsuSpec(rsu_id=3, carriageway=1, tx=Transmitter(x_m=300.0, y_m=-6.0))
    ch = channel or ChannelParams()
    return RadioLinks([spec], ch, capacity, np.array(lanes), [0.0], seed, (-50.0, 1000.0))


def _bind(links: RadioLinks, x: np.ndarray, lane: np.ndarray, absent: np.ndarray) -> np.ndarray:
    key = np.arange(links.capacity, dtype=np.int64) + 100
    links.bind(x, absent, lane, key, np.ones(links.capacity))
    return key


def test_radio_links_give_the_exact_median_power_at_lane_centres() -> None:
    """No shadowing or fading: the simulator's kernels give the channel model's RSSI."""
    links = _links()
    cap = links.capacity
    x = np.array([100.0, 250.0, 299.0, 310.0, 150.0, 5000.0, 200.0, 0.0])
    lane = np.array([1, 1, 0, 1, 0, 1, 1, 0], dtype=np.int64)
    absent = np.zeros(cap, dtype=np.int64)
    absent[6] = 1  # no vehicle in that row this tick
    _bind(links, x, lane, absent)
    frames, n_links = links.receive(np.array([0], dtype=np.int64), 1)
    tx = links.specs[0].tx
    exact = mean_rx_power_dbm(links.channel, tx, x, links.lanes_y_m[lane])
    heard = exact >= links.channel.detect_dbm
    in_range = (absent == 0) & (np.abs(x - tx.x_m) < links.ranges[0])
    assert n_links == int(in_range.sum())
    assert frames.vehicle.tolist() == np.flatnonzero(heard & in_range).tolist()  # sorted rows
    assert 5 not in frames.vehicle  # out of range
    assert 6 not in frames.vehicle  # absent
    assert np.abs(frames.rssi_dbm - exact[frames.vehicle]).max() < 0.05
    assert set(frames.rsu_id.tolist()) == {3}
    spec = links.specs[0]
    assert (frames.zone_speed_kmh == spec.zone_speed_kmh).all()
    assert (frames.zone_length_m == spec.zone_length_m).all()
    assert (frames.zone_offset_m == spec.payload_offset_m).all()
    # positioning by RSSI: no marker, bearing or place announced
    for name in ("marker_offset_m", "bearing_deg", "zone_lat_deg", "zone_lon_deg"):
        assert np.isnan(getattr(frames, name)).all()
    np.testing.assert_array_equal(frames.verified, frames.decoded)
    assert links.count.tolist() == [int(v in frames.vehicle) for v in range(cap)]


def _heard(frames: Frames) -> dict[int, tuple[float, bool]]:
    """Row -> (RSSI, decoded) of its frame."""
    return {
        int(v): (float(r), bool(d))
        for v, r, d in zip(frames.vehicle, frames.rssi_dbm, frames.decoded, strict=True)
    }


def test_radio_draws_are_keyed_by_vehicle_and_tick() -> None:
    """Shadowing, fading and decoding follow the vehicle, not its row or the other vehicles.

    The same vehicles in other rows, with others around them, meet the same
    channel tick by tick; another seed meets another one.
    """
    ch = replace(
        ChannelParams(),
        shadowing_db=4.0,
        fading=FadingParams(model="rician", k_factor_db=3.0),
    )
    cap = 6
    a, b, c = _links(cap, channel=ch), _links(cap, channel=ch), _links(cap, channel=ch, seed=12)
    lane = np.zeros(cap, dtype=np.int64)
    xa, xb = np.zeros(cap), np.zeros(cap)
    absent_a = np.array([0, 0, 0, 1, 1, 1])
    absent_b = np.zeros(cap, dtype=np.int64)  # a fourth vehicle in row 1 here
    key = np.arange(cap, dtype=np.int64)
    a.bind(xa, absent_a, lane, key, np.ones(cap))
    key_b = np.array([2, 50, 0, 1, 7, 8])  # the same three vehicles, other rows
    b.bind(xb, absent_b, lane, key_b, np.ones(cap))
    c.bind(xa, absent_a, lane, key, np.ones(cap))
    beacon = np.array([0], dtype=np.int64)
    rows_b = {0: 2, 1: 3, 2: 0}  # vehicle -> its row in b
    differs = compared = 0
    for tick in range(1, 200):
        xa[:3] = np.array([0.0, 40.0, 150.0]) + 2.5 * tick
        xb[[2, 3, 0]] = xa[:3]
        xb[[1, 4, 5]] = [100.0, 5000.0, 5000.0]
        fa, _ = a.receive(beacon, tick)
        got_a = _heard(fa)
        fb, _ = b.receive(beacon, tick)
        got_b = _heard(fb)
        for v in range(3):
            assert got_a.get(v) == got_b.get(rows_b[v])
            compared += v in got_a
        c.receive(beacon, tick)
        differs += int(a.pair_rssi[0] != c.pair_rssi[0])
    assert compared > 400  # frames heard, not only silence
    assert differs > 100  # another seed: another channel


def test_a_stale_binding_is_refused() -> None:
    links = _links()
    cap = links.capacity
    _bind(links, np.zeros(cap), np.zeros(cap, dtype=np.int64), np.zeros(cap, dtype=np.int64))
    links.resize(2 * cap)
    with pytest.raises(ParameterError):
        links.receive(np.array([0], dtype=np.int64), 1)


@pytest.mark.parametrize("rate_hz", [10.0, 4.0, 1.0])
def test_beacon_mask_is_the_floor_rule(rate_hz: float) -> None:
    """Exactly the RSUs whose beacon count floor((t - phase) f) changed in the tick."""
    phases = np.array([0.0, 0.037, 0.1, 0.0999999])
    enabled = np.array([True, True, True, False])
    dt = 0.1
    for k in range(1, 400):
        t = k / 10.0  # SUMO's clock: integer milliseconds / 1000
        due = [
            r
            for r, ph in enumerate(phases)
            if enabled[r] and math.floor((t - ph) * rate_hz) != math.floor((t - dt - ph) * rate_hz)
        ]
        mask = kn.beacon_mask(t, dt, rate_hz, phases, enabled)
        assert [r for r in range(4) if mask >> r & 1] == due


def _snapshot(state: object) -> dict[str, np.ndarray]:
    return {k: v.copy() for k, v in vars(state).items()}


def test_idle_rows_are_the_controllers_fixed_point() -> None:
    """What the co-simulation skips: an idle row, stepped with no frame, stays as it is.

    One vehicle drives past an RSU heard over 500 m either side, and on until
    the controller forgets it; at every tick where the pool calls its row
    idle, a tick with no frame changes no array of its state (so the runner
    may skip the controller then), and a row that tracks an RSU, even one
    done with, is not idle.
    """
    p = IvuParams()
    pool = IvuPool(p, capacity=1)
    row = pool.add("car")
    pool.state.rows(row, row + 1).listening_since(0.0)
    pool.state.rows(row, row + 1).no_pole_before(0.0)
    idle = np.zeros(1, dtype=bool)
    pool.idle(pool.state.mode, idle)
    assert idle[0]  # a fresh row
    rng = np.random.default_rng(3)
    x, v = 0.0, 90 / 3.6
    seen_idle = seen_busy = 0
    for k in range(1, 4000):
        d = math.hypot(1000.0 - x, 6.0)
        rx = -30.0 - 20.0 * math.log10(d) + 2.0 * rng.standard_normal()
        heard = abs(x - 1000.0) < 500.0
        frames = Frames.make([0], rssi_dbm=rx, rsu_id=5) if heard else Frames.empty()
        inp = TickInputs.make(1, time_s=k * 0.1, speed_mps=v, odometer_m=x, frames=frames)
        if idle[0]:
            seen_idle += 1
            before = _snapshot(pool.state)
            quiet = TickInputs.make(1, time_s=k * 0.1, speed_mps=v, odometer_m=x)
            _, c = step(pool.state, quiet, p)
            assert c.limit_mps[0] == p.release_limit_mps
            after = _snapshot(pool.state)
            if k == 1:
                # The one change a never-stepped row sees: init_state's binding slot
                # (0) becomes "none" (-1); nothing but IvuState.binding() reads it.
                assert after["VI"][0, VI_SLOT] == -1
                after["VI"][0, VI_SLOT] = before["VI"][0, VI_SLOT]
            # The row's clock (the last tick's time, for rule 1) is the one thing a
            # tick always moves; a skipped tick leaves it behind, and rule 1 then
            # reads the gap as the longer tick it was.
            assert after["VF"][0, VF_LAST_T] == k * 0.1
            after["VF"][0, VF_LAST_T] = before["VF"][0, VF_LAST_T]
            for name, arr in after.items():
                np.testing.assert_array_equal(arr, before[name], err_msg=name)
        else:
            seen_busy += 1
        _, c = step(pool.state, inp, p)
        pool.idle(c.state, idle)
        if (pool.state.SI[0, :, 0] != -1).any():
            assert not idle[0]
        v = max(min(c.limit_mps[0], 90 / 3.6), 0.5)
        x += v * 0.1
    assert seen_idle > 300  # before the RSU and once it is forgotten
    assert seen_busy > 300
    assert idle[0]


def test_pool_frees_rows_as_fresh_listening_rows() -> None:
    """A freed row is reset at once: LISTENING with the release limit, as init_state."""
    params = IvuParams()
    pool = IvuPool(params, capacity=2)
    a = pool.add("a")
    pool.state.VI[a, :] = [int(IvuMode.BRAKING), 0]
    pool.state.limit_mps[a] = 1.0
    pool.state.SI[a, 0, 0] = 7  # tracking RSU 7
    pool.state.GP[a] = 0.25
    pool.remove("a")
    fresh = init_state(1, params)
    assert pool.state.mode[a] == int(IvuMode.LISTENING)
    assert pool.state.limit_mps[a] == fresh.limit_mps[0]
    for name in ("SF", "SI", "HF", "GP", "GM", "GF", "VF", "VI"):
        np.testing.assert_array_equal(getattr(pool.state, name)[a], getattr(fresh, name)[0])
    assert pool.vehicle_of[a] is None


def test_user_network_lines_keep_the_lane_centres_and_a_grid() -> None:
    ys = user_lanes_y_m([0.0, 3.2])
    assert {0.0, 3.2} <= set(ys.tolist())
    assert np.all(np.diff(ys) > 0)
    assert ys[0] == pytest.approx(-40.0)
    assert ys[-1] == pytest.approx(43.0)
    # any lateral position within the span is at most half a grid step from a line
    probe = np.linspace(-40.0, 43.0, 1001)
    assert np.abs(probe[:, None] - ys[None, :]).min(axis=1).max() <= 0.5 * USER_GRID_M + 1e-9


def test_the_radio_constants_are_the_engines() -> None:
    """The tables' margin and PER step are the engine's: the same site, the same links."""
    from rfbump.sim import engine
    from rfbump.sumo import radio_link

    assert radio_link.TABLE_MARGIN_M == engine._TABLE_MARGIN_M
    assert radio_link.PER_STEP_DB == engine._PER_STEP_DB


def _tables(n: int, cap: int) -> tuple[np.ndarray, ...]:
    FF = np.zeros((kn.FF_ROWS, n))
    FF[[kn.FF_BUMP_KMH, kn.FF_ZONE_KMH]] = -1.0
    FF[[kn.FF_V_PREV, kn.FF_ALONG0, kn.FF_RELEASE_START_M, kn.FF_RELEASED_AFTER_M]] = np.nan
    FF[kn.FF_MIN_LIMIT_KMH] = np.inf
    FI = np.zeros((kn.FI_ROWS, n), dtype=np.int64)
    FI[kn.FI_ROW] = -1
    PF = np.zeros((kn.PF_ROWS, cap))
    PF[kn.PF_ODO_SCALE] = 1.0
    PI = np.zeros((kn.PI_ROWS, cap), dtype=np.int64)
    return FF, FI, PF, PI


def _observe(
    xy: list[float], v: list[float], FF: np.ndarray, FI: np.ndarray, **kw: object
) -> tuple:
    k = len(v)
    PF, PI = kw.pop("PF"), kw.pop("PI")  # type: ignore[misc]
    starts = np.array([[450.0], [450.0]])
    zones = np.array([[20.0], [np.nan]])
    prof = np.zeros(2 * 240)
    nan1 = np.full(1, np.nan)
    return kn.observe(
        k,
        np.arange(k, dtype=np.int64),
        np.array(xy),
        np.array(v),
        nan1,
        nan1,
        True,
        900.0,
        0.1,
        FF,
        FI,
        starts,
        zones,
        3.0,
        -600.0,
        5.0,
        prof,
        prof.copy(),
        3.0,
        True,
        PF,
        PI,
        kw.get("frame", np.array([0.0, 0.0, 1.0, 0.0])),
        kw.get("lanes", np.array([-5.25, -1.75, 1.75, 5.25])),
        kw.get("idle", np.ones(PF.shape[1], dtype=bool)),
    )


def test_observe_derives_acceleration_odometer_and_the_ivu_rows() -> None:
    FF, FI, PF, PI = _tables(3, 4)
    FI[kn.FI_CW] = [0, 1, 0]  # eastbound, westbound, eastbound
    FI[kn.FI_EQUIPPED] = [1, 1, 0]
    FI[kn.FI_ROW] = [2, 0, -1]
    PF[kn.PF_ODO_SCALE, 0] = 1.01  # the westbound car's odometer reads 1 % long
    idle = np.array([False, True, True, True])
    # step 1: first sight of each vehicle
    hard, present, busy = _observe(
        [100.0, -1.75, 800.0, 1.75, 452.0, -1.7], [30.0, 20.0, 5.0], FF, FI, PF=PF, PI=PI,
        idle=idle,
    )  # fmt: skip
    assert (hard, present, busy) == (0, 2, 1)  # row 0 (the westbound car) is busy
    assert PI[kn.PI_ABSENT].tolist() == [0, 1, 0, 1]
    assert PF[kn.PF_ODO, [2, 0]].tolist() == [0.0, 0.0]
    assert PI[kn.PI_LANE, [2, 0]].tolist() == [1, 2]  # nearest lane centre
    assert PF[kn.PF_REL, 2] == pytest.approx(100.0 - 450.0)
    assert PF[kn.PF_REL, 0] == pytest.approx((900.0 - 800.0) - 450.0)  # westbound: along = L - x
    assert FF[kn.FF_BUMP_KMH, 2] == pytest.approx(5.0 * 3.6)  # on the bump site
    # step 2: the first vehicle brakes at 4 m/s^2 (hard), the second gently
    hard, _, _ = _observe(
        [102.6, -1.75, 797.95, 1.75, 452.4, -1.7], [29.6, 19.9, 4.0], FF, FI, PF=PF, PI=PI
    )
    assert hard == 2  # the first (-4 m/s^2) and the unequipped third (-10 m/s^2)
    assert FI[kn.FI_HARD_ANY].tolist() == [1, 0, 1]
    assert PF[kn.PF_ODO, 2] == pytest.approx(2.6)
    assert PF[kn.PF_ODO, 0] == pytest.approx(2.05 * 1.01)  # the IVU's odometer, scale error in
    # still braking hard: the same event goes on
    hard, _, _ = _observe(
        [105.0, -1.75, 796.0, 1.75, 452.8, -1.7], [29.1, 19.8, 4.0], FF, FI, PF=PF, PI=PI
    )
    assert hard == 0


def test_observe_rotates_a_user_network_into_the_rsu_frame() -> None:
    FF, FI, PF, PI = _tables(1, 1)
    FI[kn.FI_EQUIPPED] = 1
    FI[kn.FI_ROW] = 0
    h = math.radians(30.0)
    frame = np.array([10.0, 20.0, math.cos(h), math.sin(h)])
    # 50 m along the frame's x and 3.2 m to its left, in network coordinates
    px = 10.0 + 50.0 * math.cos(h) - 3.2 * math.sin(h)
    py = 20.0 + 50.0 * math.sin(h) + 3.2 * math.cos(h)
    _observe([px, py], [10.0], FF, FI, PF=PF, PI=PI, frame=frame, lanes=np.array([0.0, 3.2]))
    assert PF[kn.PF_X, 0] == pytest.approx(50.0)
    assert PI[kn.PI_LANE, 0] == 1


def test_commands_lower_at_once_lift_at_once_and_thin_out_rises() -> None:
    FF, FI, PF, PI = _tables(1, 1)
    PI[kn.PI_GI, 0] = 0
    PF[kn.PF_TYPE_MAX, 0] = 50.0
    PF[kn.PF_COMMANDED, 0] = 50.0
    out_row, out_speed = np.zeros(1, dtype=np.int64), np.zeros(1)
    release = 33.3
    zone_ids, zone_mps = np.array([4, -2], dtype=np.int64), np.array([1.67, 6 / 3.6])
    rels = iter(np.arange(-300.0, 300.0, 2.0))

    def tick(limit: float, rsu: int = 4) -> list[float]:
        PF[kn.PF_REL, 0] = next(rels)
        n = kn.commands(
            np.array([limit]),
            np.array([rsu], dtype=np.int64),
            zone_ids,
            zone_mps,
            release * 0.999,
            1e-3,
            0.5,
            PF,
            PI,
            FF,
            FI,
            out_row,
            out_speed,
        )
        return out_speed[:n].tolist()

    assert tick(release, rsu=-1) == []  # not limited: the type's own maximum, unchanged
    sent = [tick(lim) for lim in (20.0, 19.3, 19.3, 1.67)]
    assert sent == [[20.0], [19.3], [], [1.67]]  # every lower limit goes out, at once
    assert FF[kn.FF_MIN_LIMIT_KMH, 0] == pytest.approx(1.67 * 3.6)
    assert np.isnan(FF[kn.FF_RELEASE_START_M, 0])  # held at the zone's speed
    at = PF[kn.PF_REL, 0]
    ramp = [tick(1.67 + 0.2 * i) for i in range(1, 8)]
    assert FF[kn.FF_RELEASE_START_M, 0] == pytest.approx(at + 2.0)  # the hold ended there
    # rising: once it has risen 0.5 m/s since the last command, never above the IVU's limit
    assert [len(r) for r in ramp] == [0, 0, 1, 0, 0, 1, 0]
    assert ramp[2][0] == pytest.approx(1.67 + 0.6)
    assert ramp[5][0] == pytest.approx(1.67 + 1.2)
    assert PF[kn.PF_COMMANDED, 0] <= 1.67 + 0.2 * 7
    assert FI[kn.FI_LIMITED_NOW, 0] == 1
    lifted_at = PF[kn.PF_REL, 0] + 2.0
    assert tick(release, rsu=-1) == [50.0]  # lifted: straight back to the type's maximum
    assert FI[kn.FI_LIMITED_NOW, 0] == 0
    assert FI[kn.FI_EPISODES, 0] == 1
    assert FF[kn.FF_RELEASED_AFTER_M, 0] == pytest.approx(lifted_at)
    # A limit that never held a zone's speed ends no hold; a lift straight
    # from the hold ends it where the limit is lifted.
    start = FF[kn.FF_RELEASE_START_M, 0]
    tick(10.0)
    tick(release, rsu=-1)
    assert FF[kn.FF_RELEASE_START_M, 0] == start
    assert FI[kn.FI_EPISODES, 0] == 2
    tick(6 / 3.6, rsu=-2)  # the fallback zone's speed
    tick(release, rsu=-1)
    assert FF[kn.FF_RELEASE_START_M, 0] == FF[kn.FF_RELEASED_AFTER_M, 0]


@needs_libsumo
def test_speed_derived_quantities_are_sumos_own(tmp_path: pathlib.Path) -> None:
    """SUMO's acceleration is its change of speed per step; the odometer follows x.

    The co-simulation subscribes position and speed only and derives the rest
    (kernels.observe): checked here against SUMO's own VAR_ACCELERATION
    (exactly) and VAR_DISTANCE on a generated road, for every vehicle in
    every step. SUMO's odometer also counts the 0.1 m internal lane of each
    junction (the bump site's two on this road), which has no extent along x.
    """
    from rfbump.sumo.runner import _libsumo, _sumo_args, prepare
    from rfbump.sumo.scenario import Demand, Road, cosim_plan, two_way_road

    sc = cosim_plan(
        two_way_road(
            name="derive",
            road=Road(length_m=900.0, bump_position_m=450.0),
            demand=replace(Demand(), duration_s=60.0, eastbound_vph=2000.0, westbound_vph=1500.0),
        )
    )
    prep = prepare(sc, tmp_path)
    ls = _libsumo()
    c = ls.constants
    P, S, A, D = c.VAR_POSITION, c.VAR_SPEED, c.VAR_ACCELERATION, c.VAR_DISTANCE
    (tmp_path / "out").mkdir()
    ls.start(_sumo_args(prep, tmp_path / "out", 400.0, ssm=False))
    along0: dict[str, float] = {}
    v_prev: dict[str, float] = {}
    worst_a = worst_odo = 0.0
    braking = 0
    try:
        while ls.simulation.getMinExpectedNumber() > 0:
            ls.simulationStep()
            for vid in ls.simulation.getDepartedIDList():
                ls.vehicle.subscribe(vid, [P, S, A, D])
            for vid, r in ls.vehicle.getAllSubscriptionResults().items():
                east = prep.vehicles[vid].carriageway == "eastbound"
                along = r[P][0] if east else sc.road.length_m - r[P][0]
                a = (r[S] - v_prev[vid]) / sc.step_length_s if vid in v_prev else 0.0
                v_prev[vid] = r[S]
                worst_a = max(worst_a, abs(a - r[A]))
                braking += r[A] < -1.0
                worst_odo = max(worst_odo, abs(along - along0.setdefault(vid, along) - r[D]))
    finally:
        ls.close()
    assert braking > 0  # the traffic does brake
    assert worst_a < 1e-9
    assert worst_odo <= 2 * 0.1 + 1e-6
