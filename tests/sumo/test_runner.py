"""The co-simulation's coupling: what its fused kernels derive from SUMO, and the radio."""

from __future__ import annotations

import importlib.util
import math
import pathlib
from dataclasses import replace

import numpy as np
import pytest

from rfbump.errors import ParameterError
from rfbump.ivu.controller import BoundStep, IvuMode, IvuParams, TickInputs, init_state, step
from rfbump.radio.channel import ChannelParams, Transmitter, mean_rx_power_dbm
from rfbump.radio.link_budget import rx_power_dbm
from rfbump.sim.scenario import RsuSpec
from rfbump.sumo import kernels as kn
from rfbump.sumo.ivu_pool import IvuPool
from rfbump.sumo.radio_link import USER_GRID_M, RadioLinks, user_lanes_y_m

HAVE_LIBSUMO = importlib.util.find_spec("libsumo") is not None
needs_libsumo = pytest.mark.skipif(
    not HAVE_LIBSUMO, reason="SKIPPED LOUDLY: libsumo is not installed (pip install 'rfbump[sumo]')"
)


def _links(capacity: int = 8, lanes: tuple[float, ...] = (-5.25, -1.75)) -> RadioLinks:
    spec = RsuSpec(rsu_id=3, carriageway=1, tx=Transmitter(x_m=300.0, y_m=-6.0))
    return RadioLinks([spec], ChannelParams(), capacity, np.array(lanes), [0.0])


def _frames(n: int) -> tuple[np.ndarray, ...]:
    f, b = np.zeros(n), np.zeros(n, dtype=bool)
    i = np.zeros(n, np.int64)
    first = (b.copy(), f.copy(), b.copy(), f.copy(), f.copy(), f.copy(), i.copy(), b)
    return (*first, f.copy(), i.copy(), f.copy(), f.copy(), f.copy())


def test_radio_links_give_the_exact_median_power_at_lane_centres() -> None:
    """No shadowing or fading: the kernel's tabulated RSSI is the channel model's."""
    links = _links()
    cap = links.capacity
    x = np.array([100.0, 250.0, 299.0, 310.0, 150.0, 5000.0, 200.0, 0.0])
    lane = np.array([1, 1, 0, 1, 0, 1, 1, 0], dtype=np.int64)
    absent = np.zeros(cap, dtype=np.int64)
    absent[6] = 1  # no vehicle in that row this tick
    out = _frames(cap)
    tabs = np.zeros(32, dtype=bool)
    links.receive(
        np.array([0], dtype=np.int64),
        x,
        absent,
        lane,
        np.ones(cap, dtype=np.int64),
        np.full(cap, -1, dtype=np.int64),
        np.zeros(cap, dtype=np.int8),
        tabs,
        tabs,
        np.random.default_rng(1),
        out,
    )
    got, rssi, _, zs, _, _, rid, served, rssi2, rid2 = out[:10]
    tx = links.specs[0].tx
    exact = mean_rx_power_dbm(links.channel, tx, x, links.lanes_y_m[lane])
    heard = exact >= links.channel.detect_dbm
    expect = heard & (absent == 0) & (np.abs(x - tx.x_m) < links.ranges[0])
    assert got.tolist() == expect.tolist()
    assert not got[5]  # out of range
    assert not got[6]  # absent
    assert np.abs(rssi[got] - exact[got]).max() < 0.05
    assert set(rid[got].tolist()) == {3}
    assert served[got].all()  # the RSU serves direction +1, as every row here
    assert np.all(zs[got] == links.specs[0].zone_speed_kmh)
    assert (rid2 == -1).all()
    assert np.isnan(rssi2).all()


def test_bound_radio_is_receive_draw_for_draw() -> None:
    """bind() + receive_bound() give receive()'s frames from the same random stream."""
    a, b = _links(), _links()
    cap = a.capacity
    rng = np.random.default_rng(5)
    x = rng.uniform(-200.0, 800.0, cap)
    lane = rng.integers(0, 2, cap)
    absent = (rng.random(cap) < 0.2).astype(np.int64)
    rows = (np.ones(cap, dtype=np.int64), np.full(cap, -1, dtype=np.int64))
    mode = np.zeros(cap, dtype=np.int8)
    tabs = np.zeros(32, dtype=bool)
    out_a, out_b = _frames(cap), _frames(cap)
    b.bind(x, absent, lane, *rows, mode, tabs, tabs, out_b)
    beacon = np.array([0], dtype=np.int64)
    ra, rb = np.random.default_rng(9), np.random.default_rng(9)
    for _ in range(20):
        x += 3.0
        na = a.receive(beacon, x, absent, lane, *rows, mode, tabs, tabs, ra, out_a)
        assert b.receive_bound(beacon, rb) == na
        for u, v in zip(out_a, out_b, strict=True):
            np.testing.assert_array_equal(u, v)
    assert ra.random() == rb.random()  # the streams advanced alike
    b.resize(2 * cap)
    with pytest.raises(ParameterError):
        b.receive_bound(beacon, rb)  # stale binding


@pytest.mark.parametrize("rate_hz", [10.0, 4.0, 1.0])
def test_beacon_mask_is_the_floor_rule(rate_hz: float) -> None:
    """Exactly the RSUs whose beacon count floor((t - phase) f) changed in the tick."""
    links = _links()
    links.phases_s = []  # (the kernel reads its own copies, set at construction)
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


def test_bound_step_is_step() -> None:
    """BoundStep on refilled input buffers gives step()'s state and outputs, tick by tick."""
    p = IvuParams()
    n = 6
    a, b = init_state(n, p), init_state(n, p)
    rng = np.random.default_rng(3)
    inp = TickInputs.quiet(n, time_s=0.0, speed_mps=0.0, odometer_m=0.0)
    bound = BoundStep(b, inp, p)
    x0 = rng.uniform(-300.0, 0.0, n)
    x = x0.copy()
    v = np.full(n, 100 / 3.6)
    modes = set()
    for k in range(900):
        inp.time_s.fill(k * 0.1)
        inp.speed_mps[:] = v
        inp.odometer_m[:] = x - x0
        d = np.hypot(500.0 - x, 5.0)
        r = rx_power_dbm(d) + 4.0 * rng.standard_normal(n)
        inp.frame_received[:] = (r > -90.0) & (x < 600.0)
        inp.rssi_dbm[:] = np.where(inp.frame_received, r, np.nan)
        _, c = step(a, inp, p)
        bound()
        np.testing.assert_array_equal(b.limit_mps, c.limit_mps)
        np.testing.assert_array_equal(b.mode, c.state)
        np.testing.assert_array_equal(bound.prev_state, c.prev_state)
        np.testing.assert_array_equal(bound.entered, c.entered)
        np.testing.assert_array_equal(bound.distance_estimate_m, c.distance_estimate_m)
        np.testing.assert_array_equal(bound.distance_sigma_m, c.distance_sigma_m)
        np.testing.assert_array_equal(bound.direction, c.direction)
        modes |= set(c.state.tolist())
        v = np.maximum(np.minimum(c.limit_mps, v + 0.2), 0.0)
        x = x + v * 0.1
    for name in ("rsu_pos_m", "passed_m", "samples", "served_ids", "trend"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    np.testing.assert_array_equal(a.bank.x, b.bank.x)
    # the drive went through the episode, not only LISTENING
    assert {int(IvuMode.BRAKING), int(IvuMode.ZONE)} <= modes


def test_pool_frees_rows_as_fresh_listening_rows() -> None:
    """A freed row is reset at once: LISTENING with the release limit, as init_state."""
    params = IvuParams()
    pool = IvuPool(params, capacity=2)
    a = pool.add("a")
    pool.state.mode[a] = int(IvuMode.BRAKING)
    pool.state.limit_mps[a] = 1.0
    pool.state.rsu_pos_m[a] = 480.0
    pool.state.fir.buffer[a, :] = 7.0
    pool.remove("a")
    fresh = init_state(1, params)
    assert pool.state.mode[a] == int(IvuMode.LISTENING)
    assert pool.state.limit_mps[a] == fresh.limit_mps[0]
    np.testing.assert_array_equal(pool.state.rsu_pos_m[a], fresh.rsu_pos_m[0])  # NaN
    np.testing.assert_array_equal(pool.state.fir.buffer[a], fresh.fir.buffer[0])


def test_user_network_lines_keep_the_lane_centres_and_a_grid() -> None:
    ys = user_lanes_y_m([0.0, 3.2])
    assert {0.0, 3.2} <= set(ys.tolist())
    assert np.all(np.diff(ys) > 0)
    assert ys[0] == pytest.approx(-40.0)
    assert ys[-1] == pytest.approx(43.0)
    # any lateral position within the span is at most half a grid step from a line
    probe = np.linspace(-40.0, 43.0, 1001)
    assert np.abs(probe[:, None] - ys[None, :]).min(axis=1).max() <= 0.5 * USER_GRID_M + 1e-9


def _tables(n: int, cap: int) -> tuple[np.ndarray, ...]:
    FF = np.zeros((kn.FF_ROWS, n))
    FF[[kn.FF_BUMP_KMH, kn.FF_ZONE_KMH]] = -1.0
    FF[[kn.FF_V_PREV, kn.FF_ALONG0, kn.FF_RELEASE_START_M, kn.FF_RELEASED_AFTER_M]] = np.nan
    FF[kn.FF_MIN_LIMIT_KMH] = np.inf
    FI = np.zeros((kn.FI_ROWS, n), dtype=np.int64)
    FI[kn.FI_ROW] = -1
    PF = np.zeros((kn.PF_ROWS, cap))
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
        np.zeros(PF.shape[1], dtype=np.int8),
        0,
    )


def test_observe_derives_acceleration_odometer_and_the_ivu_rows() -> None:
    FF, FI, PF, PI = _tables(3, 4)
    FI[kn.FI_CW] = [0, 1, 0]  # eastbound, westbound, eastbound
    FI[kn.FI_EQUIPPED] = [1, 1, 0]
    FI[kn.FI_ROW] = [2, 0, -1]
    # step 1: first sight of each vehicle
    hard, present, busy = _observe(
        [100.0, -1.75, 800.0, 1.75, 452.0, -1.7], [30.0, 20.0, 5.0], FF, FI, PF=PF, PI=PI
    )
    assert (hard, present, busy) == (0, 2, 0)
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
    assert PF[kn.PF_ODO, 0] == pytest.approx(2.05)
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


def test_commands_lower_at_once_lift_at_once_and_thin_out_the_ramp() -> None:
    FF, FI, PF, PI = _tables(1, 1)
    PI[kn.PI_GI, 0] = 0
    PF[kn.PF_TYPE_MAX, 0] = 50.0
    PF[kn.PF_COMMANDED, 0] = 50.0
    out_row, out_speed = np.zeros(1, dtype=np.int64), np.zeros(1)
    release = 33.3

    def tick(limit: float, state: int = 0) -> list[float]:
        n = kn.commands(
            np.array([limit]),
            np.array([state], dtype=np.int8),
            7,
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

    assert tick(release) == []  # not limited: the type's own maximum, unchanged
    sent = [tick(lim) for lim in (20.0, 19.3, 19.3, 1.67)]
    assert sent == [[20.0], [19.3], [], [1.67]]  # every lower limit goes out, at once
    assert FF[kn.FF_MIN_LIMIT_KMH, 0] == pytest.approx(1.67 * 3.6)
    ramp = [tick(1.67 + 0.2 * i, state=7) for i in range(1, 8)]
    # rising: once it has risen 0.5 m/s since the last command, never above the IVU's limit
    assert [len(r) for r in ramp] == [0, 0, 1, 0, 0, 1, 0]
    assert ramp[2][0] == pytest.approx(1.67 + 0.6)
    assert ramp[5][0] == pytest.approx(1.67 + 1.2)
    assert PF[kn.PF_COMMANDED, 0] <= 1.67 + 0.2 * 7
    assert FI[kn.FI_LIMITED_NOW, 0] == 1
    assert tick(release) == [50.0]  # lifted: straight back to the type's maximum
    assert FI[kn.FI_LIMITED_NOW, 0] == 0
    assert FI[kn.FI_EPISODES, 0] == 1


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
    from rfbump.sumo.scenario import Demand, Road, SumoScenario

    sc = SumoScenario(
        name="derive",
        road=Road(length_m=900.0, bump_position_m=450.0),
        demand=replace(Demand(), duration_s=60.0, eastbound_vph=2000.0, westbound_vph=1500.0),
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
