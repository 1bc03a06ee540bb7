"""Which RSU's frame an IVU gets in the co-simulation: the simulator's rule, in any link order.

The simulator (``rfbump.sim.kernels``, the per-tick radio kernel) keeps, per
vehicle, the frame with the highest *score*: the RSSI, plus a large bonus for
the RSU the IVU tracks in a tracking mode (minus one for an RSU it ignores).
The co-simulation must compare scores the same way whichever RSU's link is
evaluated first; comparing a later link's score with the earlier link's raw
RSSI let a stronger, untracked RSU (an eastbound vehicle in the main beam of
the westbound RSU) take the frame from the RSU an IVU brakes for.
"""

from __future__ import annotations

import importlib.util
import pathlib
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

pytestmark = pytest.mark.sumo

if importlib.util.find_spec("libsumo") is None:  # pragma: no cover - CI installs the extra
    pytest.skip(
        "SKIPPED LOUDLY: libsumo is not installed (pip install 'rfbump[sumo]')",
        allow_module_level=True,
    )

from rfbump.ivu.controller import IvuMode  # noqa: E402
from rfbump.sumo.runner import Prepared, _Fleet, _RfControl, prepare  # noqa: E402
from rfbump.sumo.scenario import Demand, Road, Rsu, SumoScenario  # noqa: E402


class _Vehicle:
    """The three libsumo vehicle calls the IVU control makes, recorded."""

    def __init__(self) -> None:
        self.max_speed: dict[str, float] = {}

    def getVehicleClass(self, vid: str) -> str:  # libsumo's names
        return "passenger"

    def getMaxSpeed(self, vid: str) -> float:
        return 50.0

    def setMaxSpeed(self, vid: str, speed: float) -> None:
        self.max_speed[vid] = speed


class _Libsumo:
    def __init__(self) -> None:
        self.vehicle = _Vehicle()


class _Link:
    """A link that delivers one frame of fixed RSSI to local vehicle 0 every tick."""

    def __init__(self, spec: Any, rssi_dbm: float) -> None:
        self.spec = spec
        self.rssi_dbm = rssi_dbm

    def beacon_due(self, time_s: float, dt_s: float) -> bool:
        return True

    def reset_rows(self, row: int) -> None:
        pass

    def resize(self, capacity: int) -> None:
        pass

    def receive(
        self, rows: Any, x_m: Any, y_m: Any, rng: np.random.Generator
    ) -> tuple[Any, Any, Any]:
        return np.array([0]), np.array([self.rssi_dbm]), np.array([True])


@pytest.fixture(scope="module")
def two_rsus(tmp_path_factory: pytest.TempPathFactory) -> Prepared:
    sc = SumoScenario(
        name="selection",
        seed=3,
        road=Road(length_m=1300.0, bump_position_m=600.0, more_bump_positions_m=(850.0,)),
        rsus=(Rsu(bump_position_m=600.0), Rsu(bump_position_m=850.0)),
        demand=replace(Demand(), duration_s=30.0, eastbound_vph=600.0, westbound_vph=600.0),
    )
    out: pathlib.Path = tmp_path_factory.mktemp("selection")
    return prepare(sc, out)


def _frame(
    prep: Prepared, mode: IvuMode, tracked: int, rssi: tuple[float, float]
) -> tuple[int, float, list[int]]:
    """The frame an eastbound IVU in ``mode``, tracking link ``tracked``, gets."""
    fleet = _Fleet(prep)
    rf = _RfControl(prep, _Libsumo(), fleet, school_only=False)
    rf.links = [_Link(link.spec, r) for link, r in zip(rf.links, rssi, strict=True)]
    vid = next(v for v, d in prep.vehicles.items() if d.carriageway == "eastbound")
    gi = fleet.index[vid]
    rf.depart(vid, gi)
    row = int(fleet.row[gi])
    st = rf.pool.state
    st.mode[row] = int(mode)
    st.rsu_id[row] = int(rf.rsu_ids[tracked])
    one = np.array([0])
    rf.tick(
        1.0,
        [vid],
        one,
        np.array([gi]),
        np.array([100.0]),
        np.array([-1.6]),
        np.array([10.0]),
        np.array([100.0]),
        np.array([-500.0]),
    )
    return int(rf.b_rid[row]), float(rf.b_rssi[row]), [int(r) for r in rf.rsu_ids]


@pytest.mark.parametrize("tracked", [0, 1])
def test_the_tracked_rsu_wins_while_braking_in_either_link_order(
    two_rsus: Prepared, tracked: int
) -> None:
    # The tracked RSU is the weaker one, first or second in link order.
    rssi = (-85.0, -60.0) if tracked == 0 else (-60.0, -85.0)
    rid, got_dbm, ids = _frame(two_rsus, IvuMode.BRAKING, tracked, rssi)
    assert rid == ids[tracked]
    assert got_dbm == rssi[tracked]  # the RSSI itself, not the score


def test_before_braking_the_strongest_frame_goes_to_the_ivu(two_rsus: Prepared) -> None:
    rid, got_dbm, ids = _frame(two_rsus, IvuMode.RANGING, 0, (-85.0, -60.0))
    assert (rid, got_dbm) == (ids[1], -60.0)
    rid, got_dbm, ids = _frame(two_rsus, IvuMode.RANGING, 1, (-60.0, -85.0))
    assert (rid, got_dbm) == (ids[0], -60.0)
