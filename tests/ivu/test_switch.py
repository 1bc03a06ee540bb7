"""Two RSUs in a row: the IVU settles on the nearer one and serves both, in order."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import pytest

from rfbump.ivu.controller import IvuMode, IvuParams, TickInputs, init_state, step
from rfbump.radio.link_budget import rx_power_dbm

from .conftest import follow_limit

RSU_M = (1000.0, 1250.0)  # ids 1 and 2, both for this carriageway
OFFSET_M, LENGTH_M = 80.0, 20.0  # each zone: 80 m past its RSU, 20 m long
LATERAL_M = 5.0


@dataclass
class Run:
    x_m: np.ndarray
    v_mps: np.ndarray
    limit_mps: np.ndarray
    state: np.ndarray
    tracked: np.ndarray  # the RSU id the IVU tracks after each tick (-1: none)

    def zone_max_kmh(self, rsu: int, rsu_m: tuple[float, float] = RSU_M) -> float:
        start = rsu_m[rsu] + OFFSET_M
        inside = (self.x_m >= start) & (self.x_m <= start + LENGTH_M)
        return float(self.v_mps[inside].max() * 3.6)

    def new_tracks_before(self, x_m: float) -> int:
        new = np.isin(self.state, (IvuMode.DECODING, IvuMode.ACQUIRING))
        restarted = new[1:] & (~new[:-1] | (self.tracked[1:] != self.tracked[:-1]))
        return int(np.sum(restarted & (self.x_m[1:] < x_m)))


def _drive(
    params: IvuParams,
    *,
    seed: int,
    sigma_db: float = 4.0,
    first_heard_from_m: float = 0.0,
    tracked_lost: float = 0.0,
    v0_mps: float = 100 / 3.6,
    duration_s: float = 400.0,
    dt_s: float = 0.1,
    rsu_m: tuple[float, float] = RSU_M,
    second: bool = True,
    shadow_db: float = 0.0,
    decorrelation_m: float = 20.0,
) -> Run:
    """One vehicle past both RSUs, the frames handed over by the simulator's rule.

    Every RSU's frame has its own scatter (``sigma_db``, independent per frame);
    before braking the strongest frame goes first, while braking or in a zone
    the tracked RSU's frame comes first when received (``tracked_lost``: the
    share of ticks it is not); the other RSU's frame, when also received, is the
    tick's second frame (``second=False``: no second frame, the simulator
    before session 6). RSU 1 is heard only from ``first_heard_from_m`` on.
    ``shadow_db``: log-normal shadowing per RSU, correlated over distance
    (Gudmundson, ``decorrelation_m``), on top of the per-frame scatter.
    """
    rng = np.random.default_rng(seed)
    st = init_state(1, params)
    x = odo = 0.0
    v = v0_mps
    shadow = np.zeros(2)
    x_prev = -np.inf
    rows: dict[str, list[float]] = {k: [] for k in ("x", "v", "lim", "st", "trk")}
    for k in range(int(duration_s / dt_s)):
        t = k * dt_s
        d = np.hypot(np.array(rsu_m) - x, LATERAL_M)
        ahead = np.array(rsu_m) - x
        rho = np.exp(-abs(x - x_prev) / decorrelation_m)
        shadow = rho * shadow + shadow_db * np.sqrt(1.0 - rho * rho) * rng.standard_normal(2)
        x_prev = x
        r = rx_power_dbm(d) + shadow + sigma_db * rng.standard_normal(2)
        heard = (r > -90.0) & (ahead > -100.0)
        heard[0] &= x >= first_heard_from_m
        holding = int(st.mode[0]) in (IvuMode.BRAKING, IvuMode.ZONE)
        pick = -1
        if heard.any():
            pick = int(np.argmax(np.where(heard, r, -np.inf)))
            tracked = int(st.rsu_id[0]) - 1
            if holding and 0 <= tracked < 2 and heard[tracked] and rng.random() >= tracked_lost:
                pick = tracked
        sec = 1 - pick if pick >= 0 and second and heard[1 - pick] else -1
        inp = TickInputs.make(
            1,
            time_s=t,
            speed_mps=v,
            odometer_m=odo,
            frame_received=pick >= 0,
            rssi_dbm=r[pick] if pick >= 0 else np.nan,
            zone_speed_kmh=6.0,
            zone_length_m=LENGTH_M,
            zone_offset_m=OFFSET_M,
            rsu_id=pick + 1 if pick >= 0 else 0,
            rssi2_dbm=r[sec] if sec >= 0 else np.nan,
            rsu2_id=sec + 1 if sec >= 0 else -1,
            zone_speed2_kmh=6.0,
            zone_length2_m=LENGTH_M,
            zone_offset2_m=OFFSET_M,
        )
        st, c = step(st, inp, params)
        rows["x"].append(x)
        rows["v"].append(v)
        rows["lim"].append(float(c.limit_mps[0]))
        rows["st"].append(int(c.state[0]))
        rows["trk"].append(int(c.rsu_id[0]))
        v = float(follow_limit(v, c.limit_mps[0], v0_mps, dt_s))
        x += v * dt_s
        odo += v * dt_s
    return Run(
        x_m=np.array(rows["x"]),
        v_mps=np.array(rows["v"]),
        limit_mps=np.array(rows["lim"]),
        state=np.array(rows["st"]),
        tracked=np.array(rows["trk"]),
    )


def test_two_rsus_heard_together_do_not_flip_the_track() -> None:
    # Far out the two RSUs' frames are within a few dB of each other and take
    # turns being the strongest. Comparing smoothed levels, the IVU keeps one
    # track (or moves once, to the nearer RSU) instead of restarting on every
    # frame that beats the tracked RSU's level.
    p = IvuParams()
    for seed in range(3):
        run = _drive(p, seed=seed)
        assert run.new_tracks_before(800.0) <= 3, seed
        braking = run.state == IvuMode.BRAKING
        first = int(np.argmax(braking))
        assert braking.any()
        assert run.tracked[first] == 1  # the nearer RSU first
        assert run.zone_max_kmh(0) <= 12.0
        assert run.zone_max_kmh(1) <= 12.0
        assert run.limit_mps[-1] >= p.release_limit_mps - 1e-9


def test_a_nearer_rsu_takes_over_the_first_stage_and_the_limit_holds() -> None:
    # RSU 1 is hidden until 700 m: the IVU first tracks RSU 2 and, with an
    # early bound (k_sigma = 4), starts the first stage for it. RSU 1's
    # frames, stronger, then reach it (second, or first on the ticks RSU 2's
    # is lost): it
    # switches to RSU 1 without letting the limit rise, and serves both zones.
    p = IvuParams(k_sigma=4.0)
    for seed in range(3):
        run = _drive(p, seed=seed, first_heard_from_m=700.0, tracked_lost=0.3, v0_mps=120 / 3.6)
        early = run.x_m < 700.0
        assert (run.tracked[early & (run.tracked >= 0)] == 2).any(), seed
        stage1 = early & (run.state == IvuMode.BRAKING)
        assert stage1.any(), seed
        on_first = (run.tracked == 1) & (run.x_m > 700.0) & (run.x_m < RSU_M[0])
        assert on_first.any(), seed
        # From the first stage's start to the first zone's end the limit stays
        # at or below the approach speed, switch or not.
        k0 = int(np.argmax(run.limit_mps <= p.approach_speed_mps + 1e-9))
        upto = run.x_m <= RSU_M[0] + OFFSET_M + LENGTH_M
        assert (run.limit_mps[k0:][upto[k0:]] <= p.approach_speed_mps + 1e-9).all(), seed
        assert run.zone_max_kmh(0) <= 12.0, seed
        assert run.zone_max_kmh(1) <= 12.0, seed
        assert run.limit_mps[-1] >= p.release_limit_mps - 1e-9, seed


def test_without_the_stage_one_switch_the_first_zone_is_missed() -> None:
    # The same drive with the switch margin out of reach: the IVU stays on
    # RSU 2 and crosses RSU 1's zone at the approach speed (what the
    # simulator's two_rsus scenario showed before the switch existed).
    p = replace(IvuParams(k_sigma=4.0), switch_margin_db=100.0)
    run = _drive(p, seed=0, first_heard_from_m=700.0, tracked_lost=0.3, v0_mps=120 / 3.6)
    assert run.zone_max_kmh(0) > 12.0


def test_the_next_rsu_ranged_under_the_hold_starts_its_episode_there() -> None:
    # The second RSU 130 m after the first, and a wide late bound (k_sigma = 4):
    # the first zone's odometric hold still keeps the zone speed when the
    # second RSU's track is ranged. Its episode starts under the hold, at the
    # held limit: the vehicle never speeds up between the zones, and there is
    # no braking onset after the second. (The simulator's case, where braking
    # waited for the hold to lift and came past the zone crossed under it, is
    # the sweep's; measured in the README.)
    rsus = (1000.0, 1130.0)
    p = IvuParams(k_sigma=4.0)
    vz = 6.0 / 3.6
    for seed in range(3):
        run = _drive(p, seed=seed, rsu_m=rsus, sigma_db=2.0)
        on_second = (run.tracked == 2) & (run.state == IvuMode.BRAKING)
        assert on_second.any(), seed
        k = int(np.argmax(on_second))
        assert run.limit_mps[k] <= vz + 1e-9, seed
        between = (run.x_m > rsus[0] + OFFSET_M + LENGTH_M) & (run.x_m < rsus[1] + OFFSET_M)
        assert run.limit_mps[between].max() <= vz + 1e-9, seed
        assert run.zone_max_kmh(0, rsus) <= 12.0, seed
        assert run.zone_max_kmh(1, rsus) <= 12.0, seed
        past = np.flatnonzero(run.x_m > rsus[1] + OFFSET_M + LENGTH_M)
        assert (np.diff(run.limit_mps[past]) >= -1e-9).all(), seed
        assert run.limit_mps[-1] >= p.release_limit_mps - 1e-9, seed


def test_a_vehicle_released_by_the_cap_is_not_braked_past_the_zone() -> None:
    # An early bound (k_sigma = 4) holds the zone speed far before the zone,
    # and a short cap (max_limited_s = 20 s) releases the vehicle, before the
    # RSU's peak. Every 7th tick brings a frame of the other carriageway's RSU
    # (99), which frees the tracker once released. The RSU may be tracked again
    # and its zone served, but once its peak is behind a timed-out RSU is
    # remembered like a served one: no episode starts past the zone (in the
    # simulator a fresh track started near the pole braked vehicles there).
    # The approach speed is allowed back past the estimated pole, as before
    # item 29: held to zone_lift_mps (12 km/h) instead, the second episode
    # times out 40 m past the pole, before the RSSI has fallen enough to fix
    # its peak, and a third track brakes 12 m past the zone (at the default
    # 300 s limit, that takes a crawl of 1 km past the estimated pole).
    p = IvuParams(k_sigma=4.0, max_limited_s=20.0)
    p = replace(p, zone_lift_mps=p.approach_speed_mps)
    zone_end = 600.0
    for seed in range(3):
        rng = np.random.default_rng(seed)
        st = init_state(1, p)
        x = odo = 0.0
        v = 120 / 3.6
        xs, modes, limits = [], [], []
        for k in range(1500):
            other = k % 7 == 0
            r = rx_power_dbm(np.hypot(500.0 - x, 5.0)) + 3.0 * rng.standard_normal()
            inp = TickInputs.make(
                1,
                time_s=k * 0.1,
                speed_mps=v,
                odometer_m=odo,
                frame_received=r > -90.0 and x < 700.0,
                rssi_dbm=r,
                rsu_id=99 if other else 1,
                served_direction=not other,
            )
            st, c = step(st, inp, p)
            xs.append(x)
            modes.append(int(c.state[0]))
            limits.append(float(c.limit_mps[0]))
            v = float(follow_limit(v, c.limit_mps[0], 120 / 3.6, 0.1))
            x += v * 0.1
            odo += v * 0.1
        m, xa = np.array(modes), np.array(xs)
        entries = np.flatnonzero((m[1:] == IvuMode.BRAKING) & (m[:-1] != IvuMode.BRAKING)) + 1
        assert entries.size >= 2, seed  # timed out before the peak: tracked again
        assert (xa[entries] < zone_end).all(), seed
        assert limits[-1] >= p.release_limit_mps - 1e-9, seed


def test_a_nearer_rsu_heard_only_in_the_rare_lost_ticks_still_takes_over() -> None:
    # As above, but the tracked RSU's frame is lost in only 5 % of the ticks:
    # while braking the nearer RSU is heard seconds apart. Its smoother is
    # kept across those gaps (shorter than one smoothing length) and three
    # frames 9 dB stronger than the tracked RSU's level are enough: both zones
    # are served on every seed (session 4's rule missed the first on seed 4).
    p = IvuParams(k_sigma=4.0)
    for seed in range(6):
        run = _drive(p, seed=seed, first_heard_from_m=700.0, tracked_lost=0.05, v0_mps=120 / 3.6)
        on_first = (run.tracked == 1) & (run.x_m > 700.0) & (run.x_m < RSU_M[0])
        assert on_first.any(), seed
        assert run.zone_max_kmh(0) <= 12.0, seed
        assert run.zone_max_kmh(1) <= 12.0, seed
        assert run.limit_mps[-1] >= p.release_limit_mps - 1e-9, seed


def test_a_nearer_rsu_heard_as_the_second_frame_takes_over_while_braking() -> None:
    # The tracked RSU's frame is never lost while braking, so the nearer RSU
    # reaches the IVU only as the tick's second frame (a receiver hears both):
    # that is enough to switch to it in the first stage and serve both zones.
    p = IvuParams(k_sigma=4.0)
    for seed in range(4):
        run = _drive(p, seed=seed, first_heard_from_m=700.0, v0_mps=120 / 3.6)
        on_first = (run.tracked == 1) & (run.x_m > 700.0) & (run.x_m < RSU_M[0])
        assert on_first.any(), seed
        assert run.zone_max_kmh(0) <= 12.0, seed
        assert run.zone_max_kmh(1) <= 12.0, seed
        assert run.limit_mps[-1] >= p.release_limit_mps - 1e-9, seed
    # Without the second frame the IVU stays on the farther RSU and crosses
    # the first zone at the approach speed.
    run = _drive(p, seed=0, first_heard_from_m=700.0, v0_mps=120 / 3.6, second=False)
    assert run.zone_max_kmh(0) > 12.0


def test_the_tracked_rsus_frame_counts_when_it_comes_second() -> None:
    # Before braking the strongest frame comes first. Here another RSU's is
    # 1 dB stronger every tick (under the 3 dB switch margin) and the tracked
    # RSU's comes second: the IVU keeps its track and takes every one of its
    # frames (were only the first frame read, the tracked RSU would go unheard
    # and its track be dropped after lost_s).
    p = IvuParams()
    st = init_state(1, p)
    n = 150
    for k in range(n):
        x = 10.0 * k * 0.1 * 3.0  # 30 m/s
        inp = TickInputs.make(
            1,
            time_s=k * 0.1,
            speed_mps=30.0,
            odometer_m=x,
            frame_received=True,
            rssi_dbm=-69.0 if k else -70.0,
            rsu_id=2 if k else 1,
            rssi2_dbm=-70.0 if k else np.nan,
            rsu2_id=1 if k else -1,
            zone_speed2_kmh=6.0,
            zone_length2_m=LENGTH_M,
            zone_offset2_m=OFFSET_M,
        )
        st, c = step(st, inp, p)
        assert int(c.rsu_id[0]) == 1, k
        assert int(c.state[0]) != IvuMode.LISTENING, k
    assert int(st.samples[0]) == n
    assert int(st.alt_rsu_id[0]) == 2


@pytest.mark.parametrize("seed", [8, 25, 53, 54])
def test_the_next_rsu_under_the_hold_starts_its_episode_before_the_direction_is_decided(
    seed: int,
) -> None:
    # Correlated shadowing (6 dB, 20 m) on top of the per-frame scatter: released
    # from RSU 1's zone at walking speed, the vehicle tracks RSU 2 some 150 m
    # before its pole, where the direction test stays undecided for tens of
    # metres. An undecided call whose estimate has narrowed to approach_sigma_m
    # starts RSU 2's episode under the hold; with session 5's rules (waiting for
    # a confident call) the hold lifted and on these four seeds the vehicle met
    # RSU 2's zone at 17-100 km/h. (Over 120 such drives, seeds 0-59 at 4
    # and 6 dB, 4 drives still cross a zone above 12 km/h, against 6 before.)
    p = IvuParams()
    run = _drive(p, seed=seed, sigma_db=4.0, shadow_db=6.0, v0_mps=100 / 3.6, duration_s=900.0)
    assert run.zone_max_kmh(0) <= 12.0
    assert run.zone_max_kmh(1) <= 12.0
    assert run.limit_mps[-1] >= p.release_limit_mps - 1e-9


def _frames_tick(t: float, v: float, x: float, frames: list[tuple[float, int]]) -> TickInputs:
    """One tick's inputs from ``frames`` ((RSSI, RSU id), in the order handed over):
    the first is the tick's frame, the second (if any) its second frame."""
    two = len(frames) > 1
    return TickInputs.make(
        1,
        time_s=t,
        speed_mps=v,
        odometer_m=x,
        frame_received=bool(frames),
        rssi_dbm=frames[0][0] if frames else np.nan,
        rsu_id=frames[0][1] if frames else 0,
        zone_speed_kmh=6.0,
        zone_length_m=LENGTH_M,
        zone_offset_m=OFFSET_M,
        rssi2_dbm=frames[1][0] if two else np.nan,
        rsu2_id=frames[1][1] if two else -1,
        zone_speed2_kmh=6.0,
        zone_length2_m=LENGTH_M,
        zone_offset2_m=OFFSET_M,
    )


def _burst_drive(
    burst_at_m: float, heard_from_m: float, burst_db: float = 16.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RSU 1 heard only from ``heard_from_m`` (6 dB louder than the link); RSU 2's
    RSSI ``burst_db`` up over 30 m from ``burst_at_m``, then 4 dB under the link to
    850 m. The tracked RSU's frame comes first, the other's second. Returns
    position, limit [km/h] and tracked RSU after each tick."""
    p = IvuParams(two_stage=True)
    st = init_state(1, p)
    x, v = 0.0, 100 / 3.6
    xs, lims, trk = [], [], []
    for k in range(8000):
        r2 = float(rx_power_dbm(np.hypot(RSU_M[1] - x, LATERAL_M)))
        if burst_at_m <= x < burst_at_m + 30.0:
            r2 += burst_db
        elif burst_at_m + 30.0 <= x < 850.0:
            r2 -= 4.0
        r1 = float(rx_power_dbm(np.hypot(RSU_M[0] - x, LATERAL_M))) + 6.0
        frames = [(r1, 1)] if heard_from_m <= x < RSU_M[0] + 100.0 else []
        if r2 > -95.0 and x < RSU_M[1] + 100.0:
            frames.append((r2, 2))
        tracked = int(st.rsu_id[0])
        frames.sort(key=lambda f: (f[1] != tracked, -f[0]))  # the tracked RSU's first
        st, c = step(st, _frames_tick(k * 0.1, v, x, frames), p)
        xs.append(x)
        lims.append(float(c.limit_mps[0]) * 3.6)
        trk.append(int(c.rsu_id[0]))
        v = float(follow_limit(v, c.limit_mps[0], 100 / 3.6, 0.1))
        x += v * 0.1
        if x > 1500.0:
            break
    return np.array(xs), np.array(lims), np.array(trk)


def _zones_at_the_zone_speed(xa: np.ndarray, la: np.ndarray) -> bool:
    return all(
        la[(xa >= r + OFFSET_M) & (xa <= r + OFFSET_M + LENGTH_M)].max() <= 6.0 + 1e-6
        for r in RSU_M
    )


@pytest.mark.parametrize("burst_at_m", [450.0, 500.0])
def test_a_nearer_rsu_takes_over_at_the_held_limit_not_once_it_is_lifted(burst_at_m: float) -> None:
    # The IVU tracks RSU 2 (RSU 1 is not heard before 870 m): a 16 dB
    # shadowing maximum of RSU 2's 500 m out capped it there, and the vehicle
    # crawls at the zone speed. Once RSU 2's RSSI comes back the cap is undone
    # and the limit starts back up to the approach speed, just as RSU 1,
    # 130 m ahead, is heard 10 dB louder. The switch to it keeps the limit
    # where it is: it no longer waits for the approach speed (before session 7
    # the limit climbed to 30 km/h first, 100 m before RSU 1's zone; traced on
    # two_rsus, such a vehicle met that zone at 30 km/h).
    heard_from = 870.0
    xa, la, ta = _burst_drive(burst_at_m, heard_from)
    assert (ta[xa < heard_from] == 2).any()  # RSU 2 tracked first
    assert ((ta == 1) & (xa < RSU_M[0])).any()  # RSU 1 taken over before its pole
    assert la[(xa >= heard_from) & (xa < RSU_M[0] + OFFSET_M)].max() <= 12.0
    assert _zones_at_the_zone_speed(xa, la)


@pytest.mark.parametrize(("heard_from_m", "burst_db"), [(900.0, 16.0), (870.0, 14.0)])
def test_the_switch_hold_does_not_keep_the_tracker_on_the_rsu_passed(
    heard_from_m: float, burst_db: float
) -> None:
    # The same drive: the switch to RSU 1 leaves its odometric hold running
    # (400 m) when RSU 1 is passed. The zone's own hold extends it, and the
    # tracker is free at the pass: RSU 2 is tracked again within 20 m of RSU 1's
    # zone's end. Before session 7 the handover waited for the switch's hold to
    # end, the tracker stayed on RSU 1 to 80 m past its zone (traced on
    # two_rsus: the next RSU taken 120 m before its pole, its zone met at
    # 92 km/h).
    xa, la, ta = _burst_drive(500.0, heard_from_m, burst_db)
    assert ((ta == 1) & (xa < RSU_M[0])).any()
    back = xa[(ta == 2) & (xa > RSU_M[0])]
    assert back.size
    assert back[0] <= RSU_M[0] + OFFSET_M + LENGTH_M + 20.0
    assert _zones_at_the_zone_speed(xa, la)


def _yagi_params() -> IvuParams:
    from rfbump.ivu.ranging import FitParams

    return IvuParams(two_stage=True, fit=FitParams(peak_offset_m=-20.0))


def _yagi(p: IvuParams, x: float, pole: float, floor_db: float = np.inf) -> float:
    """A yagi's RSSI: flat into a peak 20 m before its pole (8 dB over the site
    model's 100 m level), then falling 0.5 dB/m, to ``floor_db`` under the peak."""
    top = p.pathloss.rssi_1m_dbm - 10.0 * p.pathloss.exponent * np.log10(100.0) + 8.0
    peak = pole - 20.0
    if x <= peak:
        return float(top - 10.0 * p.pathloss.exponent * np.log10(1.0 + (peak - x) / 20.0))
    return float(top - min(0.5 * (x - peak), floor_db))


def _two_yagis_drive(
    p: IvuParams,
    rssi: Callable[[float], tuple[float, float]],
    heard_to_m: tuple[float, float],
    v0_kmh: float,
    ticks: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RSU 1 and 2's RSSI from ``rssi(x)``, each heard above -95 dBm and before
    ``heard_to_m``. Before braking the strongest frame comes first, the other
    second; while braking or in a zone the tracked RSU's first. Ends past 1.5 km.
    Returns position, speed [km/h] and tracked RSU per tick."""
    st = init_state(1, p)
    x, v = 0.0, v0_kmh / 3.6
    xs, vs, trk = [], [], []
    for k in range(ticks):
        frames = [(r, j + 1) for j, r in enumerate(rssi(x)) if r > -95.0 and x < heard_to_m[j]]
        holding = int(st.mode[0]) in (IvuMode.BRAKING, IvuMode.ZONE)
        tracked = int(st.rsu_id[0])
        frames.sort(key=lambda f: (holding and f[1] != tracked, -f[0]))
        st, c = step(st, _frames_tick(k * 0.1, v, x, frames), p)
        xs.append(x)
        vs.append(v * 3.6)
        trk.append(int(c.rsu_id[0]))
        v = float(follow_limit(v, c.limit_mps[0], v0_kmh / 3.6, 0.1))
        x += v * 0.1
        if x > 1500.0:
            break
    return np.array(xs), np.array(vs), np.array(trk)


def _switch_back_drive(dip_to_m: float, v0_kmh: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two yagis; RSU 1's 12 dB under its RSSI from 700 m to ``dip_to_m`` (a
    shadowing dip). Each heard to 150 m past its pole."""
    p = _yagi_params()

    def rssi(x: float) -> tuple[float, float]:
        dip = 12.0 if 700.0 <= x < dip_to_m else 0.0
        return _yagi(p, x, RSU_M[0]) - dip, _yagi(p, x, RSU_M[1])

    return _two_yagis_drive(p, rssi, (RSU_M[0] + 150.0, RSU_M[1] + 150.0), v0_kmh, 6000)


@pytest.mark.parametrize(("dip_to_m", "v0_kmh"), [(960.0, 80.0), (960.0, 100.0), (940.0, 80.0)])
def test_a_track_switched_back_to_an_rsu_approached_brakes_for_its_zone(
    dip_to_m: float, v0_kmh: float
) -> None:
    # RSU 1's dip hands the tracker to RSU 2 at about 760 m; RSU 1's frames,
    # strong again, take it back 10-25 m before their peak. That new track's
    # maximum comes too soon into it for item 20's rule (a track begun past a
    # pole also starts at its maximum), its acquisition ends past the pole with
    # a departure call, and the vehicle was never braked for RSU 1's zone
    # (80 km/h on 904d5e3 with dip_to_m = 960; session 10's trace of two_rsus,
    # seed 101: 78 km/h). The first track of RSU 1 had called an approach: the
    # departure is a pass of the pole, and both zones are crossed at 6 km/h.
    xa, va, ta = _switch_back_drive(dip_to_m, v0_kmh)
    assert ((ta == 2) & (xa < 900.0)).any()  # the dip handed the track to RSU 2
    assert ((ta == 1) & (xa > 900.0) & (xa < RSU_M[0])).any()  # and RSU 1 took it back
    for pole in RSU_M:
        inside = (xa >= pole + OFFSET_M) & (xa <= pole + OFFSET_M + LENGTH_M)
        assert va[inside].max() <= 6.0 + 1e-6, pole


def _slow_back_lobe_drive(stop_m: float, back_db: float) -> tuple[np.ndarray, np.ndarray]:
    """Two yagis; past its peak RSU 1's RSSI falls to ``back_db`` under it and
    stays there, heard until ``stop_m``; RSU 2's heard to 200 m past its pole.
    From 80 km/h; returns position and speed [km/h] per tick."""
    p = _yagi_params()

    def rssi(x: float) -> tuple[float, float]:
        return _yagi(p, x, RSU_M[0], back_db), _yagi(p, x, RSU_M[1])

    xa, va, _ = _two_yagis_drive(p, rssi, (stop_m, RSU_M[1] + 200.0), 80.0, 20000)
    return xa, va


@pytest.mark.parametrize(("stop_m", "back_db"), [(1255.0, 15.0), (1262.0, 15.0), (1262.0, 12.0)])
def test_a_pole_passed_while_held_for_the_one_before_gets_its_zone_held(
    stop_m: float, back_db: float
) -> None:
    # RSU 1's RSSI past its pole never falls ``pass_drop_db`` under its
    # maximum: the vehicle crawls in RSU 1's zone state past RSU 2's pole,
    # whose frames (stronger, but RSU 1's peak is behind) do not take the
    # tracker. RSU 1's frames stop 5-12 m past RSU 2's pole: RSU 1 counts as
    # passed there and its zone's hold ends 30 m (the pass credit) short of
    # 100 m on; the new track of RSU 2, begun behind its yagi, reads its
    # falling RSSI as an RSU far ahead. Before item 31 the hold ended inside
    # RSU 2's zone and the vehicle left it at 18-25 km/h (the million sweep's
    # two_rsus run 8, c57fd0b: 18.2 km/h). RSU 2's frames, heard while held,
    # rose into a maximum and fell: the hold now covers its zone too.
    xa, va = _slow_back_lobe_drive(stop_m, back_db)
    assert xa[-1] > 1490.0  # released: the drive ends at the free speed
    assert va[-1] >= 79.0
    for pole in RSU_M:
        inside = (xa >= pole + OFFSET_M) & (xa <= pole + OFFSET_M + LENGTH_M)
        assert va[inside].max() <= 6.0 + 1e-6, pole


def test_a_pass_at_a_shadowing_maximum_is_undone_when_that_rsu_comes_back_stronger() -> None:
    # Item 32, on the one drive of the 120 shadowed two-RSU drives (seeds 0-59
    # at 4 and 6 dB) that still failed: a shadowing maximum of RSU 1's 750 m
    # before its pole, as strong as the model's level 145 m from it, counted a
    # pass there. Remembered as served, RSU 1's frames were dropped while the
    # vehicle tracked RSU 2; RSU 1's zone was met at RSU 2's approach speed,
    # 30 km/h. Its smoothed RSSI rising 6 dB above that maximum now tracks it
    # again, in the zone state, before its pole.
    p = IvuParams()
    run = _drive(p, seed=56, sigma_db=4.0, shadow_db=6.0, v0_mps=100 / 3.6, duration_s=900.0)
    released = run.state == IvuMode.RELEASING
    assert (released & (run.x_m < RSU_M[0] - 500.0)).any()  # the false pass, far out
    back = (run.state == IvuMode.ZONE) & (run.tracked == 1)
    assert (back & (run.x_m > RSU_M[0] - 500.0) & (run.x_m < RSU_M[0])).any()
    assert run.zone_max_kmh(0) <= 12.0
    assert run.zone_max_kmh(1) <= 12.0
    assert run.limit_mps[-1] >= p.release_limit_mps - 1e-9


@pytest.mark.parametrize("seed", [3, 18, 29])
def test_item_32_holds_under_harsher_shadowing_than_the_shipped_sites(seed: int) -> None:
    # 8 dB of shadowing over 20 m, more than any shipped site: on these seeds the
    # second zone was met at 94 km/h before item 32. Over seeds 0-59, 23 of the
    # 120 zones were met above 12 km/h before it and 4 now (at 10 dB: 35 and 4);
    # no drive was braked past the last zone or left limited, before or after.
    p = IvuParams()
    run = _drive(p, seed=seed, sigma_db=4.0, shadow_db=8.0, v0_mps=100 / 3.6, duration_s=900.0)
    assert run.zone_max_kmh(0) <= 12.0
    assert run.zone_max_kmh(1) <= 12.0
    assert run.limit_mps[-1] >= p.release_limit_mps - 1e-9
