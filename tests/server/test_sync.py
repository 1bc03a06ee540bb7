"""The RSU agent's server client against a real ``rfbump serve`` (SQLite and PostgreSQL).

The agent loop here is :meth:`ServerSync.run` in a thread: the same loop
``rfbump rsu run --server`` uses.
"""

from __future__ import annotations

import json
import os
import stat
import threading

import httpx
import pytest

from rfbump.errors import CredentialsError
from rfbump.rsu.settings import RsuSettings
from rfbump.rsu.sync import Credentials, ServerSync, TelemetrySpool, register_device, wait_until

ADMIN_PASSWORD = "admin-password-for-tests"


def _sample(i: int) -> dict:
    return {
        "at_ms": 1_700_000_000_000 + 10_000 * i,
        "battery_soc": 0.8,
        "solar_power_w": 12.5,
        "consumption_w": 2.0,
        "beacons_sent": 100 * i,
        "uptime_s": 10.0 * i,
        "errors": 0,
    }


def test_spool_is_bounded_durable_and_ignores_a_torn_line(tmp_path) -> None:
    spool = TelemetrySpool(tmp_path / "spool.jsonl", max_samples=5)
    for i in range(8):
        spool.append(_sample(i))
    assert len(spool) == 5
    assert spool.dropped == 3
    assert [s["uptime_s"] for s in spool.peek(10)] == [30.0, 40.0, 50.0, 60.0, 70.0]
    with open(tmp_path / "spool.jsonl", "a") as f:
        f.write('{"at_ms": 12')  # a crash in the middle of an append
    again = TelemetrySpool(tmp_path / "spool.jsonl", max_samples=5)
    assert [s["uptime_s"] for s in again.peek(10)] == [30.0, 40.0, 50.0, 60.0, 70.0]
    again.remove_oldest(2)
    assert len(TelemetrySpool(tmp_path / "spool.jsonl", max_samples=5)) == 3


def test_credentials_file_errors_are_clear(tmp_path) -> None:
    with pytest.raises(CredentialsError, match="no such credentials file"):
        Credentials.load(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"server": "http://x", "rsu_id": 3, "credential": "rsu-4.abc"}))
    with pytest.raises(CredentialsError, match="not a credential of RSU 3"):
        Credentials.load(bad)


def test_register_poll_apply_report_and_conditional_polls(live_server, tmp_path) -> None:
    creds_path = tmp_path / "rsu7.json"
    creds = register_device(
        live_server.url, "admin", ADMIN_PASSWORD, {"id": 7, "name": "km 7"}, creds_path
    )
    assert stat.S_IMODE(os.stat(creds_path).st_mode) == 0o600
    assert Credentials.load(creds_path) == creds
    applied: list[RsuSettings] = []
    sync = ServerSync(creds, tmp_path / "state", applied.append)
    st = sync.step()
    assert st.online
    assert st.applied_version == 1
    assert st.reported
    admin = live_server.admin_headers()
    shadow = httpx.get(f"{live_server.url}/api/v1/rsus/7/shadow", headers=admin).json()
    assert shadow["in_sync"] is True
    # Unchanged: one sync call, and it brings no settings.
    calls, unchanged = sync.status.polls, sync.status.not_modified
    st = sync.step()
    assert not st.settings_changed
    assert (sync.status.polls, sync.status.not_modified) == (calls + 1, unchanged + 1)
    assert len(applied) == 1
    # Operator change reaches the agent on its next poll, which reports it back.
    new = {**applied[0].to_dict(), "zone_speed_kmh": 9.5}
    new.pop("version")
    r = httpx.put(f"{live_server.url}/api/v1/rsus/7/desired", json=new, headers=admin)
    assert r.status_code == 200
    sync.step()
    assert applied[-1].zone_speed_kmh == 9.5
    assert applied[-1].version == 2
    shadow = httpx.get(f"{live_server.url}/api/v1/rsus/7/shadow", headers=admin).json()
    assert shadow["reported"]["version"] == 2
    assert shadow["in_sync"]
    # The applied settings are on disk for the next start.
    again = ServerSync(creds, tmp_path / "state")
    assert again.settings is not None
    assert again.settings["version"] == 2
    sync.close()
    again.close()


def test_agent_rides_out_a_server_outage_and_backfills(live_server, tmp_path) -> None:
    creds = register_device(
        live_server.url, "admin", ADMIN_PASSWORD, {"id": 8, "name": "km 8"}, tmp_path / "c.json"
    )
    applied: list[RsuSettings] = []
    sync = ServerSync(creds, tmp_path / "state", applied.append, batch_size=7)
    for i in range(5):
        sync.record(_sample(i))
    assert sync.step().online
    live_server.kill()  # SIGKILL the server
    for i in range(5, 30):
        sync.record(_sample(i))
        st = sync.step()
        assert not st.online
        assert "keeping last settings" in (st.error or "")
    assert sync.settings is not None
    assert sync.settings["version"] == 1
    assert len(sync.spool) == 25
    live_server.start()
    assert sync.step().online
    assert len(sync.spool) == 0
    admin = live_server.admin_headers()
    got = httpx.get(f"{live_server.url}/api/v1/rsus/8/telemetry", headers=admin).json()
    assert [s["uptime_s"] for s in got] == [10.0 * i for i in range(30)]
    sync.close()


def test_agent_loop_in_a_thread_follows_changes(live_server, tmp_path) -> None:
    creds = register_device(
        live_server.url, "admin", ADMIN_PASSWORD, {"id": 9, "name": "km 9"}, tmp_path / "c.json"
    )
    applied: list[RsuSettings] = []
    sync = ServerSync(creds, tmp_path / "state", applied.append)
    stop = threading.Event()
    counter = iter(range(10_000))
    t = threading.Thread(
        target=sync.run,
        args=(stop,),
        kwargs={"interval_s": 0.1, "sample": lambda: _sample(next(counter))},
        daemon=True,
    )
    t.start()
    try:
        assert wait_until(lambda: bool(applied), 20)
        admin = live_server.admin_headers()
        body = {**applied[0].to_dict(), "enabled": False}
        body.pop("version")
        httpx.put(f"{live_server.url}/api/v1/rsus/9/desired", json=body, headers=admin)
        assert wait_until(lambda: applied[-1].enabled is False, 20)
        assert wait_until(
            lambda: httpx.get(f"{live_server.url}/api/v1/rsus/9/shadow", headers=admin).json()[
                "in_sync"
            ],
            20,
        )
    finally:
        stop.set()
        t.join(10)
        sync.close()
    got = httpx.get(f"{live_server.url}/api/v1/rsus/9/telemetry", headers=admin).json()
    assert len(got) >= 2


def test_rsu_run_with_wrong_credentials_is_one_clear_line(tmp_path) -> None:
    import subprocess
    import sys

    (tmp_path / "rsu.toml").write_text('[rsu]\nrsu_id = 3\nstate_dir = "s"\n')
    Credentials("http://127.0.0.1:9", 4, "rsu-4.secret").save(tmp_path / "c.json")
    for extra, words in [
        (["--server", "http://127.0.0.1:9"], "--server needs --credentials"),
        (["--credentials", "c.json"], "credentials of RSU 4, but the config is RSU 3"),
    ]:
        r = subprocess.run(
            [sys.executable, "-m", "rfbump", "rsu", "run", "--config", "rsu.toml", *extra],
            cwd=tmp_path, capture_output=True, text=True, timeout=60, check=False,
        )  # fmt: skip
        assert r.returncode == 2
        assert words in r.stderr
        assert "Traceback" not in r.stderr
