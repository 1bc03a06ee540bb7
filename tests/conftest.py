"""Session-wide set-up: compile the IVU controller's kernel once, before any test.

Tests start real processes (the IVU agent, the HIL rig, simulator workers,
Dask workers) that each run the controller. On a fresh clone the kernel is
not yet in Numba's on-disk cache, and several processes compiling it at once
(15-25 s each on this 2-core machine) would blow the agents' start-up
timeouts. Compiling it here first, for both array layouts (the runtime's
one-vehicle state and the simulator's chunk views), puts it in the cache.
"""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session", autouse=True)
def _compiled_controller() -> None:
    from rfbump.ivu.controller import warm_up
    from rfbump.jit import HAVE_NUMBA

    if not HAVE_NUMBA:
        return
    warm_up()
    from rfbump import scenarios
    from rfbump.sim import engine
    from rfbump.sim.scenario import override

    engine.run(
        override(scenarios.load("paper"), "vehicles", 4), engine.RunOptions(independent=True)
    )
