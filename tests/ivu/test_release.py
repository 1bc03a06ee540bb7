"""Where a limited episode ends, on a yagi site's median RSSI profile."""

from __future__ import annotations

import numpy as np

from rfbump import scenarios
from rfbump.radio.channel import mean_rx_power_dbm
from rfbump.sim.engine import make_ivu_params

from .conftest import drive_profile

ZONE_START_M, ZONE_END_M = 1080.0, 1100.0  # two_rsus' first RSU at 1000 m, zone 80 m past it


def _release_starts_m(seed: int) -> tuple[float, float]:
    """Drive past the two_rsus site's first RSU (its median RSSI plus 3 dB scatter),
    the IVU calibrated for the site; where the limit first rises past the zone,
    and the highest limit inside the zone [km/h]."""
    sc = scenarios.load("two_rsus")
    rsu = sc.rsus[0]
    lane = sc.lanes_forward_m[0]
    rng = np.random.default_rng(seed)

    def rssi(x: float) -> float:
        m = mean_rx_power_dbm(sc.channel, rsu.tx, np.array([x]), np.array([lane]))
        r = float(np.asarray(m)[0]) + 3.0 * rng.standard_normal()
        return r if r > -95.0 else float("nan")

    d = drive_profile(
        make_ivu_params(sc),
        rssi,
        x0_m=300.0,
        v0_mps=100 / 3.6,
        until_x_m=1400.0,
        decel_mps2=5.0,
        zone_speed_kmh=6.0,
        zone_length_m=20.0,
        zone_offset_m=80.0,
        rsu_id=rsu.rsu_id,
    )
    xa, la = d.x_m, d.limit_mps
    rise = np.flatnonzero((np.diff(la) > 1e-9) & (xa[1:] > ZONE_END_M))
    assert rise.size, "never released"
    inside = (xa >= ZONE_START_M) & (xa <= ZONE_END_M)
    return float(xa[rise[0] + 1]), float(la[inside].max() * 3.6)


def test_the_release_follows_the_peak_fix_not_the_receding_late_bound() -> None:
    # Past a yagi's pole the falling RSSI reads as an RSU still ahead: the
    # estimate's late bound, frozen at the pass, lay 100-150 m past the pole,
    # and a vehicle crawling at 6 km/h was held to 1,245 m on three of these six
    # seeds (session 4). With the peak fixed and the RSU passed, the release
    # counts from the later of the two fixes: it starts within 40 m of the
    # zone's end, never inside the zone.
    for seed in range(6):
        starts, zone_kmh = _release_starts_m(seed)
        assert zone_kmh <= 6.0 + 1e-6, seed
        assert ZONE_END_M < starts <= ZONE_END_M + 40.0, (seed, starts)
