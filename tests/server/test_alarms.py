"""Alarm history: raise and clear events recorded from the computed alarms."""

from __future__ import annotations

import re
import time

from rfbump.server.alarms import record_transitions
from rfbump.server.db import now_ms


def _sample(at_ms: int, soc: float) -> dict:
    return {"at_ms": at_ms, "battery_soc": soc, "solar_power_w": 5.0, "consumption_w": 2.0,
            "beacons_sent": 1, "uptime_s": 1.0}  # fmt: skip


def test_alarms_are_recorded_when_raised_and_when_cleared(client, api) -> None:
    admin = api.login()
    dev = api.device(api.add_rsu(admin, 21))
    api.add_rsu(admin, 22)
    app = client.app
    cfg = app.state.settings

    def check() -> tuple[int, int]:
        with app.state.sessionmaker() as db:
            return record_transitions(db, cfg)

    assert check() == (0, 0)  # nothing wrong yet (RSU 22 is new, not yet overdue)
    r = client.post("/api/v1/device/telemetry", json={"samples": [_sample(1000, 0.05)]},
                    headers=dev)  # fmt: skip
    assert r.status_code == 200
    assert check() == (1, 0)  # battery low on RSU 21
    assert check() == (0, 0)  # recorded once, not at every check
    r = client.post("/api/v1/device/telemetry", json={"samples": [_sample(2000, 0.9)]},
                    headers=dev)  # fmt: skip
    assert check() == (0, 1)
    history = client.get("/api/v1/alarm-history", headers=admin).json()
    assert [(e["rsu_id"], e["kind"], e["event"]) for e in history] == [
        (21, "battery_low", "cleared"),
        (21, "battery_low", "raised"),
    ]
    assert "battery at 5%" in history[1]["message"]
    assert history[0]["since_ms"] == history[1]["at_ms"]  # a clear names when it was raised
    assert client.get("/api/v1/alarm-history", params={"rsu_id": 22}, headers=admin).json() == []
    # The RSU's dashboard page lists them.
    page = client.get("/login")
    csrf = re.search(r'name="csrf" value="([^"]+)"', page.text)
    assert csrf
    r = client.post("/login", data={"username": "admin", "password": "admin-password-for-tests",
                                    "csrf": csrf.group(1)}, follow_redirects=False)  # fmt: skip
    assert r.status_code == 303
    html = client.get("/rsus/21").text
    table = html[html.index('id="alarm-history"') :]
    assert table.index("battery low cleared") < table.index("battery low raised")


def test_an_rsu_going_silent_is_recorded_offline_then_back(make_client, api) -> None:
    client = make_client(offline_after_s=0.3)
    api.client = client
    admin = api.login()
    dev = api.device(api.add_rsu(admin, 31))
    app = client.app
    sample = _sample(1000, 0.9)
    # Each check is made as of a moment just before the post it follows (not whenever a
    # loaded machine gets round to it): then the RSU was last seen less than 0.3 s before.
    posted = now_ms()
    assert client.post("/api/v1/device/telemetry", json={"samples": [sample]},
                       headers=dev).status_code == 200  # fmt: skip
    with app.state.sessionmaker() as db:
        assert record_transitions(db, app.state.settings, at_ms=posted) == (0, 0)
    time.sleep(0.5)
    with app.state.sessionmaker() as db:
        assert record_transitions(db, app.state.settings) == (1, 0)
    posted = now_ms()
    assert client.post("/api/v1/device/sync", json={"telemetry": [_sample(2000, 0.9)]},
                       headers=dev).status_code == 200  # fmt: skip
    with app.state.sessionmaker() as db:
        assert record_transitions(db, app.state.settings, at_ms=posted) == (0, 1)
    events = client.get("/api/v1/alarm-history", params={"rsu_id": 31}, headers=admin).json()
    assert [(e["kind"], e["event"]) for e in events] == [("offline", "cleared"),
                                                         ("offline", "raised")]  # fmt: skip
