"""The JSON API against SQLite and PostgreSQL: auth, roles, device scope, shadows, checks."""

from __future__ import annotations

import time

import pytest
from sqlalchemy import text
from web_support import SETTINGS


def test_health_answers_without_auth_and_reports_the_database(client) -> None:
    r = client.get("/health")
    assert r.status_code == 200
    assert r.json()["database"] == "ok"
    assert r.headers["x-frame-options"] == "DENY"
    assert r.headers["x-content-type-options"] == "nosniff"


def test_no_endpoint_but_health_and_login_answers_without_auth(client) -> None:
    open_paths = {"/health", "/api/v1/auth/login"}
    schema = client.app.openapi()
    api_calls = [
        (method.upper(), path)
        for path, ops in schema["paths"].items()
        for method in ops
        if path not in open_paths
    ]
    assert len(api_calls) >= 18
    for method, path in [*api_calls, ("GET", "/openapi.json"), ("GET", "/docs")]:
        r = client.request(method, path.replace("{rsu_id}", "1"), follow_redirects=False)
        assert r.status_code == 401, (method, path, r.status_code)
    # Dashboard pages send the browser to the login page; forms without a session too.
    for method, path in [
        ("GET", "/"),
        ("GET", "/rsus/1"),
        ("POST", "/rsus/1/settings"),
        ("POST", "/logout"),
    ]:
        r = client.request(method, path, follow_redirects=False)
        assert r.status_code == 303, (method, path)
        assert r.headers["location"] == "/login"
    assert client.get("/login").status_code == 200


def test_openapi_is_served_to_a_logged_in_user(client, api) -> None:
    admin = api.login()
    r = client.get("/openapi.json", headers=admin)
    assert r.status_code == 200
    paths = r.json()["paths"]
    assert "/api/v1/device/settings" in paths
    assert "/api/v1/rsus/{rsu_id}/desired" in paths
    assert client.get("/docs", headers=admin).status_code == 200


def test_wrong_password_is_401_and_login_is_rate_limited(make_client) -> None:
    client = make_client(login_max_failures=3)
    for _ in range(3):
        r = client.post("/api/v1/auth/login", json={"username": "admin", "password": "nope"})
        assert r.status_code == 401
    # Even the right password is refused while the limit holds.
    r = client.post(
        "/api/v1/auth/login", json={"username": "admin", "password": "admin-password-for-tests"}
    )
    assert r.status_code == 429
    assert "Retry-After" in r.headers


def test_old_login_attempts_and_expired_tokens_are_pruned_at_login(make_client) -> None:
    from sqlalchemy import func, select

    from rfbump.server.db import now_ms
    from rfbump.server.models import AuthToken, LoginAttempt

    client = make_client(login_window_s=60.0, login_retention_s=3600.0)
    t = now_ms()
    with client.app.state.sessionmaker() as db:
        db.add(LoginAttempt(username="admin", client="x", at_ms=t - 7_200_000, ok=False))
        db.add(LoginAttempt(username="admin", client="x", at_ms=t - 1_800_000, ok=False))
        db.add(AuthToken(token_hash="e" * 64, user_id=1, kind="bearer", created_ms=t - 10,
                         expires_ms=t - 1))  # fmt: skip
        db.commit()
    r = client.post(
        "/api/v1/auth/login", json={"username": "admin", "password": "admin-password-for-tests"}
    )
    assert r.status_code == 200
    with client.app.state.sessionmaker() as db:
        ages = sorted(t - a for a in db.scalars(select(LoginAttempt.at_ms)))
        tokens = db.scalar(select(func.count()).select_from(AuthToken))
    assert len(ages) == 2  # the 30-minute-old attempt and this login; not the 2-hour-old one
    assert 1_700_000 < ages[-1] < 1_900_000
    assert tokens == 1  # the new token only


def test_retention_shorter_than_the_rate_limit_window_is_refused() -> None:
    from rfbump.errors import ServerConfigError
    from rfbump.server.config import load_settings

    with pytest.raises(ServerConfigError, match="login_retention_s"):
        load_settings(login_window_s=600.0, login_retention_s=60.0)


def test_tokens_expire(make_client, monkeypatch: pytest.MonkeyPatch) -> None:
    # The server's clock, held still and then moved past the token's lifetime: a
    # wall-clock sleep made this depend on how long the login's password hash took
    # (over a second on a loaded machine, and the token had expired before its use).
    from rfbump.server import services

    clock = [services.now_ms()]
    monkeypatch.setattr(services, "now_ms", lambda: clock[0])
    client = make_client(token_ttl_s=1.0)
    r = client.post(
        "/api/v1/auth/login", json={"username": "admin", "password": "admin-password-for-tests"}
    )
    headers = {"Authorization": f"Bearer {r.json()['access_token']}"}
    clock[0] += 900
    assert client.get("/api/v1/me", headers=headers).status_code == 200
    clock[0] += 300
    assert client.get("/api/v1/me", headers=headers).status_code == 401


def test_logout_revokes_the_token(client, api) -> None:
    admin = api.login()
    assert client.post("/api/v1/auth/logout", headers=admin).status_code == 204
    assert client.get("/api/v1/me", headers=admin).status_code == 401


def test_passwords_are_stored_as_argon2_hashes(client, api) -> None:
    api.add_user(api.login(), "olu", "viewer")
    engine = client.app.state.engine
    with engine.connect() as conn:
        hashes = [row[0] for row in conn.execute(text("SELECT password_hash FROM users"))]
    assert hashes
    assert all(h.startswith("$argon2id$") for h in hashes)
    assert not any("olu-password" in h for h in hashes)


def test_roles_viewer_operator_admin(client, api) -> None:
    admin = api.login()
    api.add_rsu(admin, 1)
    viewer = api.add_user(admin, "vera", "viewer")
    operator = api.add_user(admin, "otto", "operator")
    assert client.get("/api/v1/rsus", headers=viewer).status_code == 200
    assert client.put("/api/v1/rsus/1/desired", json=SETTINGS, headers=viewer).status_code == 403
    assert client.put("/api/v1/rsus/1/desired", json=SETTINGS, headers=operator).status_code == 200
    body = {"id": 2, "name": "x"}
    assert client.post("/api/v1/rsus", json=body, headers=operator).status_code == 403
    assert client.get("/api/v1/users", headers=operator).status_code == 403
    assert client.get("/api/v1/users", headers=admin).status_code == 200


def test_device_credential_is_scoped_to_its_own_rsu(client, api) -> None:
    admin = api.login()
    cred1 = api.add_rsu(admin, 1)
    api.add_rsu(admin, 2)
    dev = api.device(cred1)
    assert client.get("/api/v1/device/settings", headers=dev).status_code == 200
    # No user endpoint, not even reading its own RSU's desired settings there.
    for method, url in [
        ("GET", "/api/v1/rsus"),
        ("GET", "/api/v1/rsus/2/desired"),
        ("GET", "/api/v1/rsus/1/desired"),
        ("PUT", "/api/v1/rsus/1/desired"),
        ("GET", "/api/v1/audit"),
    ]:
        r = client.request(method, url, headers=dev, json=SETTINGS)
        assert r.status_code == 403, (method, url)
    # A forged credential for RSU 2 with RSU 1's secret fails.
    forged = "rsu-2." + cred1.split(".", 1)[1]
    assert client.get("/api/v1/device/settings", headers=api.device(forged)).status_code == 401
    # Users may not post as a device.
    assert client.get("/api/v1/device/settings", headers=admin).status_code == 403


def test_device_credential_is_stored_hashed_and_rotates(client, api) -> None:
    admin = api.login()
    cred = api.add_rsu(admin, 5)
    with client.app.state.engine.connect() as conn:
        stored = conn.execute(text("SELECT credential_hash FROM rsus WHERE id = 5")).scalar()
    assert cred.split(".", 1)[1] not in stored
    new = client.post("/api/v1/rsus/5/credential", headers=admin).json()["credential"]
    assert client.get("/api/v1/device/settings", headers=api.device(cred)).status_code == 401
    assert client.get("/api/v1/device/settings", headers=api.device(new)).status_code == 200


def test_conditional_get_and_shadow_versions(client, api) -> None:
    admin = api.login()
    dev = api.device(api.add_rsu(admin, 1))
    r = client.get("/api/v1/device/settings", headers=dev)
    assert r.status_code == 200
    assert r.headers["etag"] == '"v1"'
    again = client.get("/api/v1/device/settings", headers={**dev, "If-None-Match": '"v1"'})
    assert again.status_code == 304
    assert again.content == b""
    assert client.get("/api/v1/rsus/1/shadow", headers=admin).json()["in_sync"] is False
    changed = {**SETTINGS, "zone_speed_kmh": 8.0}
    assert client.put("/api/v1/rsus/1/desired", json=changed, headers=admin).status_code == 200
    r = client.get("/api/v1/device/settings", headers={**dev, "If-None-Match": '"v1"'})
    assert r.status_code == 200
    assert r.json()["version"] == 2
    assert r.json()["zone_speed_kmh"] == 8
    report = r.json()
    assert client.put("/api/v1/device/reported", json=report, headers=dev).status_code == 200
    shadow = client.get("/api/v1/rsus/1/shadow", headers=admin).json()
    assert shadow["in_sync"] is True
    assert shadow["reported"]["version"] == 2
    fleet = client.get("/api/v1/rsus", headers=admin).json()
    assert fleet[0]["in_sync"] is True
    assert fleet[0]["state"] == "on"


def test_if_match_refuses_a_stale_write(client, api) -> None:
    admin = api.login()
    api.add_rsu(admin, 1)
    stale = {**admin, "If-Match": '"v0"'}
    assert client.put("/api/v1/rsus/1/desired", json=SETTINGS, headers=stale).status_code == 412
    ok = {**admin, "If-Match": '"v1"'}
    assert (
        client.put(
            "/api/v1/rsus/1/desired", json={**SETTINGS, "carriageway": 1}, headers=ok
        ).status_code
        == 200
    )


@pytest.mark.parametrize(
    ("change", "field", "words"),
    [
        ({"zone_speed_kmh": 4.0}, "zone_speed_kmh", "below the 5 km/h the RSU's certificate"),
        ({"zone_speed_kmh": 15.0}, "zone_speed_kmh", "above the near-zero maximum of 12"),
        ({"zone_length_m": 60.0}, "zone_length_m", "longer than the 50 m"),
        ({"zone_offset_m": 30.0}, "zone_offset_m", "needs 79.2 m to brake"),
        ({"timezone": "Mars/Olympus"}, "timezone", "not an IANA time zone"),
        (
            {
                "schedule": [
                    {"days": ["mon", "tue"], "start": "07:00", "end": "10:00"},
                    {"days": ["tue"], "start": "09:30", "end": "12:00"},
                ]
            },
            "schedule[1]",
            "overlaps schedule[0] at tue 09:30",
        ),
        (
            {
                "schedule": [
                    {"days": ["sun"], "start": "22:00", "end": "02:00"},
                    {"days": ["mon"], "start": "01:00", "end": "03:00"},
                ]
            },
            "schedule[1]",
            "overlaps schedule[0] at mon 01:00",
        ),
    ],
)
def test_settings_refused_with_a_reason(client, api, change, field, words) -> None:
    admin = api.login()
    api.add_rsu(admin, 1, min_zone_speed_kmh=5.0, max_zone_length_m=50.0)
    r = client.put("/api/v1/rsus/1/desired", json={**SETTINGS, **change}, headers=admin)
    assert r.status_code == 422
    detail = r.json()["detail"]
    assert detail["field"] == field
    assert words in detail["reason"]
    # Nothing changed.
    assert client.get("/api/v1/rsus/1/desired", headers=admin).json()["version"] == 1


@pytest.mark.parametrize(
    ("change", "field", "words"),
    [
        ({"zone_speed_kmh": 6.3}, "zone_speed_kmh", "0.5 steps"),
        ({"zone_length_m": 20.05}, "zone_length_m", "0.1 m steps"),
    ],
)
def test_settings_off_the_beacon_grid_are_refused(client, api, change, field, words) -> None:
    admin = api.login()
    api.add_rsu(admin, 1)
    r = client.put("/api/v1/rsus/1/desired", json={**SETTINGS, **change}, headers=admin)
    assert r.status_code == 422
    assert r.json()["detail"]["field"] == field
    assert words in r.json()["detail"]["reason"]


def test_touching_windows_and_overnight_windows_are_accepted(client, api) -> None:
    admin = api.login()
    api.add_rsu(admin, 1)
    sched = [
        {"days": ["mon", "tue", "wed", "thu", "fri"], "start": "07:00", "end": "09:00"},
        {"days": ["mon", "tue", "wed", "thu", "fri"], "start": "09:00", "end": "10:00"},
        {"days": ["sat"], "start": "22:00", "end": "02:00"},
    ]
    r = client.put("/api/v1/rsus/1/desired", json={**SETTINGS, "schedule": sched}, headers=admin)
    assert r.status_code == 200, r.text
    assert r.json()["schedule"] == sched


def test_telemetry_is_idempotent_and_drives_alarms(make_client) -> None:
    client = make_client(pending_alarm_after_s=0.001)
    from_api = client.post(
        "/api/v1/auth/login", json={"username": "admin", "password": "admin-password-for-tests"}
    )
    admin = {"Authorization": f"Bearer {from_api.json()['access_token']}"}
    r = client.post("/api/v1/rsus", json={"id": 3, "name": "km 3"}, headers=admin)
    dev = {"Authorization": f"Bearer {r.json()['credential']}"}
    samples = [
        {
            "at_ms": 1_000 * i,
            "battery_soc": 0.5 - 0.1 * i,
            "solar_power_w": 20.0,
            "consumption_w": 3.0,
            "beacons_sent": 10 * i,
            "uptime_s": float(i),
        }
        for i in range(1, 5)
    ]
    r = client.post("/api/v1/device/telemetry", json={"samples": samples}, headers=dev)
    assert r.json() == {"accepted": 4, "duplicates": 0}
    r = client.post("/api/v1/device/telemetry", json={"samples": samples[2:]}, headers=dev)
    assert r.json() == {"accepted": 0, "duplicates": 2}
    stored = client.get("/api/v1/rsus/3/telemetry", headers=admin).json()
    assert [s["at_ms"] for s in stored] == [1000, 2000, 3000, 4000]
    time.sleep(0.01)
    kinds = {a["kind"] for a in client.get("/api/v1/rsus/3/alarms", headers=admin).json()}
    assert kinds == {"battery_low", "settings_pending"}  # 10 % battery, nothing reported
    assert client.get("/api/v1/alarms", headers=admin).json()


def test_offline_alarm_for_a_silent_rsu(make_client) -> None:
    client = make_client(offline_after_s=0.001)
    r = client.post(
        "/api/v1/auth/login", json={"username": "admin", "password": "admin-password-for-tests"}
    )
    admin = {"Authorization": f"Bearer {r.json()['access_token']}"}
    client.post("/api/v1/rsus", json={"id": 9, "name": "quiet"}, headers=admin)
    time.sleep(0.01)
    alarms = client.get("/api/v1/rsus/9/alarms", headers=admin).json()
    assert [a["kind"] for a in alarms] == ["offline"]
    assert client.get("/api/v1/rsus", headers=admin).json()[0]["state"] == "offline"


def test_audit_log_records_who_changed_what_and_is_append_only(client, api) -> None:
    admin = api.login()
    api.add_rsu(admin, 1)
    client.put("/api/v1/rsus/1/desired", json={**SETTINGS, "zone_speed_kmh": 9.0}, headers=admin)
    entries = client.get("/api/v1/audit?target=rsu:1", headers=admin).json()
    change = next(e for e in entries if e["action"] == "settings.desired")
    assert change["actor"] == "admin"
    assert change["before"]["zone_speed_kmh"] == 6.0
    assert change["after"]["zone_speed_kmh"] == 9.0
    assert change["before"]["version"] == 1
    assert change["after"]["version"] == 2
    engine = client.app.state.engine
    for sql in ("UPDATE audit_log SET actor = 'mallory'", "DELETE FROM audit_log"):
        with pytest.raises(Exception, match="append-only"), engine.begin() as conn:
            conn.execute(text(sql))
    with engine.connect() as conn:
        assert conn.execute(text("SELECT count(*) FROM audit_log WHERE actor = 'admin'")).scalar()


def test_filter_fleet_by_state_and_text(client, api) -> None:
    admin = api.login()
    api.add_rsu(admin, 1, name="Ibadan toll", road="A1")
    api.add_rsu(admin, 2, name="Ojota", road="A2")
    names = [r["name"] for r in client.get("/api/v1/rsus?q=ibadan", headers=admin).json()]
    assert names == ["Ibadan toll"]
    assert len(client.get("/api/v1/rsus?state=offline", headers=admin).json()) == 2
    assert client.get("/api/v1/rsus?state=on", headers=admin).json() == []


def _certificate(rsu_id: int, min_speed: float, max_length: float):
    from rfbump.protocol import (
        Permissions,
        certificate_to_pem,
        generate_private_key,
        issue_certificate,
        public_key_to_pem,
    )

    root = generate_private_key()
    cert = issue_certificate(
        root,
        rsu_id=rsu_id,
        rsu_public_key=generate_private_key(),
        not_before_s=0,
        not_after_s=2**31,
        permissions=Permissions(min_zone_speed_kmh=min_speed, max_zone_length_m=max_length),
    )
    return certificate_to_pem(cert).decode(), public_key_to_pem(root).decode()


def test_permissions_come_from_the_rsus_certificate(client, api) -> None:
    admin = api.login()
    pem, _root = _certificate(4, 5.0, 30.0)
    api.add_rsu(admin, 4, certificate=pem)
    rsu = client.get("/api/v1/rsus/4", headers=admin).json()
    assert rsu["has_certificate"] is True
    assert rsu["permissions"] == {"min_zone_speed_kmh": 5.0, "max_zone_length_m": 30.0}
    r = client.put(
        "/api/v1/rsus/4/desired", json={**SETTINGS, "zone_speed_kmh": 4.5}, headers=admin
    )
    assert r.status_code == 422
    assert "below the 5 km/h the RSU's certificate allows" in r.json()["detail"]["reason"]
    # A certificate for another RSU, or garbage, is refused.
    r = client.post("/api/v1/rsus", json={"id": 5, "name": "x", "certificate": pem}, headers=admin)
    assert r.status_code == 422
    assert "for RSU 4, not RSU 5" in r.json()["detail"]["reason"]
    r = client.post("/api/v1/rsus", json={"id": 6, "name": "x", "certificate": "zz"}, headers=admin)
    assert r.status_code == 422


def test_certificates_must_be_signed_by_the_trusted_root(make_client, tmp_path) -> None:
    pem, root_pem = _certificate(4, 5.0, 30.0)
    _other_pem, other_root = _certificate(4, 5.0, 30.0)
    root_file = tmp_path / "root.pem"
    root_file.write_text(other_root)
    client = make_client(trust_root_file=str(root_file))
    r = client.post(
        "/api/v1/auth/login", json={"username": "admin", "password": "admin-password-for-tests"}
    )
    admin = {"Authorization": f"Bearer {r.json()['access_token']}"}
    r = client.post("/api/v1/rsus", json={"id": 4, "name": "x", "certificate": pem}, headers=admin)
    assert r.status_code == 422
    assert "not signed by the road authority's root key" in r.json()["detail"]["reason"]
    root_file.write_text(root_pem)
    r = client.post("/api/v1/rsus", json={"id": 4, "name": "x", "certificate": pem}, headers=admin)
    assert r.status_code == 201


def _sample(i: int, soc: float = 0.9) -> dict:
    return {"at_ms": 5_000 * i, "battery_soc": soc, "solar_power_w": 10.0,
            "consumption_w": 2.0, "beacons_sent": i, "uptime_s": float(i), "errors": 0}  # fmt: skip


def test_one_sync_call_carries_telemetry_report_and_brings_changed_settings(client, api) -> None:
    admin = api.login()
    dev = api.device(api.add_rsu(admin, 4))
    # First sync: the device holds nothing, so the desired settings come back.
    r = client.post("/api/v1/device/sync", json={"telemetry": [_sample(1)]}, headers=dev)
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["desired_version"] == 1
    assert body["desired"]["version"] == 1
    assert (body["accepted"], body["duplicates"]) == (1, 0)
    assert body["poll_interval_s"] == 10
    assert r.headers["etag"] == '"v1"'
    # It reports what it applies, resends the sample (a lost answer) and adds one.
    sync = {"desired_version": 1, "reported": body["desired"],
            "telemetry": [_sample(1), _sample(2, 0.1)]}  # fmt: skip
    r = client.post("/api/v1/device/sync", json=sync, headers=dev)
    assert r.json() == {"desired_version": 1, "desired": None, "accepted": 1, "duplicates": 1,
                        "poll_interval_s": 10.0}  # fmt: skip
    shadow = client.get("/api/v1/rsus/4/shadow", headers=admin).json()
    assert shadow["in_sync"] is True
    rsu = client.get("/api/v1/rsus/4", headers=admin).json()
    assert rsu["battery_soc"] == 0.1  # the newest sample's
    assert rsu["state"] == "on"
    stored = client.get("/api/v1/rsus/4/telemetry", headers=admin).json()
    assert [s["at_ms"] for s in stored] == [5000, 10000]
    audit = client.get("/api/v1/audit", params={"target": "rsu:4"}, headers=admin).json()
    assert [e["action"] for e in audit].count("settings.reported") == 1
    # An operator's change comes back with the next sync, and only then.
    changed = {**SETTINGS, "zone_speed_kmh": 9.0}
    assert client.put("/api/v1/rsus/4/desired", json=changed, headers=admin).status_code == 200
    r = client.post("/api/v1/device/sync", json={"desired_version": 1}, headers=dev)
    assert r.json()["desired"]["zone_speed_kmh"] == 9.0
    assert r.json()["desired_version"] == 2
    r = client.post("/api/v1/device/sync", json={"desired_version": 2}, headers=dev)
    assert r.json()["desired"] is None


def test_sync_refuses_wrong_credentials_and_user_tokens(client, api) -> None:
    admin = api.login()
    cred = api.add_rsu(admin, 5)
    api.add_rsu(admin, 6)
    body = {"telemetry": [_sample(1)]}
    forged = cred.replace("rsu-5.", "rsu-6.")  # RSU 5's secret presented as RSU 6
    for headers, code in [
        (api.device(forged), 401),
        (api.device("rsu-99." + cred.split(".", 1)[1]), 401),
        (api.device("rsu-5.x"), 401),
        (api.device("rsu-99999999999.x"), 401),
        ({}, 401),
        (admin, 403),
        ({"Authorization": "Bearer not-a-token"}, 401),
    ]:
        r = client.post("/api/v1/device/sync", json=body, headers=headers)
        assert r.status_code == code, (headers, r.text)
    assert client.get("/api/v1/rsus/6/telemetry", headers=admin).json() == []
    bad = {"telemetry": [{**_sample(1), "battery_soc": 2.0}]}
    assert client.post("/api/v1/device/sync", json=bad, headers=api.device(cred)).status_code == 422


def test_a_batch_serves_many_rsus_in_one_transaction_and_isolates_bad_credentials(
    client, api
) -> None:
    from rfbump.server import security
    from rfbump.server.devicesync import SyncRequest

    admin = api.login()
    creds = {i: api.add_rsu(admin, i) for i in range(10, 20)}
    batcher = client.app.state.device_sync
    requests = []
    for i, cred in creds.items():
        rsu_id, secret = security.parse_device_credential(cred)
        requests.append(SyncRequest(rsu_id, security.token_digest(secret), frozenset({1}),
                                    [_sample(i)]))  # fmt: skip
    requests.append(SyncRequest(10, security.token_digest("wrong"), samples=[_sample(99)]))
    results = batcher.process(requests)
    assert [r.authorized for r in results] == [True] * 10 + [False]
    assert all(r.accepted == 1 and r.desired is None for r in results[:10])
    for i in creds:
        got = client.get(f"/api/v1/rsus/{i}/telemetry", headers=admin).json()
        assert [s["at_ms"] for s in got] == [5000 * i]
