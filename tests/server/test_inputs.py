"""Hostile and sloppy input to the server, one test per class found (issue 23).

Each of these answered 500, stored a bad value, or coerced a value loosely
before. Every refusal must be a 4xx that names what is wrong, and store nothing.
"""

from __future__ import annotations

import json
import time

import pytest
from web_support import SETTINGS, SETTINGS_FORM, _browser_login, _csrf


def _version(client, admin, rsu_id: int = 1) -> int:
    return int(client.get(f"/api/v1/rsus/{rsu_id}/desired", headers=admin).json()["version"])


def _raw_request(server, method: str, path: str, headers: dict[str, bytes], body: bytes = b""):
    """One request over a real socket, its header bytes exactly as given (a TestClient
    re-encodes them), as a client that sends Latin-1 bytes would."""
    import http.client
    from urllib.parse import urlsplit

    url = urlsplit(server.url)
    conn = http.client.HTTPConnection(url.hostname, url.port, timeout=30)
    try:
        conn.putrequest(method, path)
        for name, value in {**headers, "Content-Length": str(len(body)).encode()}.items():
            conn.putheader(name, value)
        conn.endheaders(body)
        response = conn.getresponse()
        return response.status, response.read().decode("utf-8", "replace")
    finally:
        conn.close()


@pytest.mark.integration
def test_non_ascii_digits_in_credentials_and_entity_tags_over_a_real_socket(live_server) -> None:
    """'²' is a digit to str.isdigit and not to int: a 500, some of them without logging in."""
    import httpx

    admin = live_server.admin_headers()
    r = httpx.post(live_server.url + "/api/v1/rsus", json={"id": 1, "name": "x"}, headers=admin)
    device = {"Authorization": f"Bearer {r.json()['credential']}".encode()}
    json_type = {"Content-Type": b"application/json"}
    for cred in ("rsu-\u00b2.abc", "rsu-1\u00b3.abc", "rsu-\u00b9\u00b2.x"):
        auth = {"Authorization": f"Bearer {cred}".encode("latin-1")}
        assert _raw_request(live_server, "POST", "/api/v1/device/sync", {**auth, **json_type},
                            b"{}")[0] == 401  # fmt: skip
        assert _raw_request(live_server, "GET", "/api/v1/rsus", auth)[0] == 401
    admin_b = {k: v.encode() for k, v in admin.items()}
    status, text = _raw_request(
        live_server, "PUT", "/api/v1/rsus/1/desired",
        {**admin_b, **json_type, "If-Match": '"v\u00b2"'.encode("latin-1")},
        json.dumps(SETTINGS).encode(),
    )  # fmt: skip
    assert (status, json.loads(text)["detail"]) == (412, 'If-Match must be "v<N>"')
    tag = {"If-None-Match": '"v\u00b9"'.encode("latin-1")}
    status, _ = _raw_request(live_server, "GET", "/api/v1/device/settings", {**device, **tag})
    assert status == 200  # a tag that names no version matches nothing
    r = httpx.get(live_server.url + "/api/v1/rsus/1/desired", headers=admin)
    assert r.json()["version"] == 1


def test_non_ascii_digits_in_the_dashboard_form(client, api) -> None:
    admin = api.login()
    api.add_rsu(admin, 1)
    _browser_login(client)
    csrf = _csrf(client.get("/rsus/1").text)
    form = {**SETTINGS_FORM, "version": "²", "csrf": csrf}
    r = client.post("/rsus/1/settings", data=form, follow_redirects=False)
    assert r.status_code == 303, r.status_code  # an unreadable version is no precondition
    for field, value in (
        ("zone_speed_kmh", "٨"),
        ("zone_length_m", "1e400"),
        ("zone_offset_m", "nan"),
    ):
        r = client.post("/rsus/1/settings", data={**SETTINGS_FORM, field: value, "csrf": csrf})
        assert r.status_code == 422, (field, value, r.status_code)
        assert f"{field}: Input should be a valid number" in r.text
    assert _version(client, admin) == 2


def _numbers_bodies(token: str) -> list[tuple[str, str, str, str]]:
    sample = (
        f'{{"at_ms": 1, "battery_soc": {token}, "solar_power_w": 1, '
        '"consumption_w": 1, "beacons_sent": 1, "uptime_s": 1}'
    )
    desired = json.dumps(SETTINGS).replace('"zone_speed_kmh": 6.0', f'"zone_speed_kmh": {token}')
    return [
        ("POST", "/api/v1/auth/login", f'{{"username": {token}, "password": "x"}}', ""),
        ("POST", "/api/v1/auth/login", f'{{"username": "admin", "password": {token}}}', ""),
        ("PUT", "/api/v1/rsus/1/desired", desired, "admin"),
        ("POST", "/api/v1/rsus", f'{{"id": 2, "name": "x", "latitude_deg": {token}}}', "admin"),
        ("POST", "/api/v1/device/telemetry", f'{{"samples": [{sample}]}}', "device"),
    ]


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity", "1e400"])
def test_nan_and_infinities_are_422_everywhere_even_at_login(client, api, token: str) -> None:
    admin = api.login()
    who = {"": {}, "admin": admin, "device": api.device(api.add_rsu(admin, 1))}
    for method, path, body, as_whom in _numbers_bodies(token):
        headers = {"content-type": "application/json", **who[as_whom]}
        r = client.request(method, path, content=body, headers=headers)
        assert r.status_code == 422, (path, body, r.status_code, r.text[:200])
        detail = r.json()["detail"]
        assert detail
        assert all({"loc", "msg", "type"} <= set(e) for e in detail)
        assert "input" not in r.text
    assert _version(client, admin) == 1
    assert client.get("/api/v1/rsus/1/telemetry", headers=admin).json() == []


@pytest.mark.parametrize(
    "name", ["America", "Mars/Olympus", "localtime", "posixrules", "Factory", "right/UTC",
             "Africa/Lagos\n", "", "../etc/passwd", "Africa/Lagos\x00"],
)  # fmt: skip
def test_timezones_that_are_not_iana_zones_are_refused_everywhere(client, api, name: str) -> None:
    admin = api.login()
    api.add_rsu(admin, 1)
    r = client.put("/api/v1/rsus/1/desired", json={**SETTINGS, "timezone": name}, headers=admin)
    assert r.status_code == 422, r.text
    r = client.post("/api/v1/rsus", json={"id": 2, "name": "x", "timezone": name}, headers=admin)
    assert r.status_code == 422, r.text
    assert client.get("/api/v1/rsus/2", headers=admin).status_code == 404
    assert _version(client, admin) == 1


def test_the_rsu_agent_refuses_the_same_timezones() -> None:
    from rfbump.errors import SettingsError
    from rfbump.rsu.settings import RsuSettings

    for name in ("America", "localtime", "posixrules", "Factory", "right/UTC"):
        with pytest.raises(SettingsError, match="timezone"):
            RsuSettings.from_dict({"timezone": name})
    assert RsuSettings.from_dict({"timezone": "Europe/Berlin"}).timezone == "Europe/Berlin"


@pytest.mark.parametrize("start", ["07:00\n", " 07:00", "٠٧:٠٠", "0７:00", "7:00", "07:00:00"])
def test_schedule_times_are_exactly_hh_mm(client, api, start: str) -> None:
    admin = api.login()
    api.add_rsu(admin, 1)
    sched = [{"days": ["mon"], "start": start, "end": "09:00"}]
    r = client.put("/api/v1/rsus/1/desired", json={**SETTINGS, "schedule": sched}, headers=admin)
    assert r.status_code == 422, r.text
    assert _version(client, admin) == 1


def test_the_rsu_agent_reads_schedule_times_as_strictly() -> None:
    from rfbump.errors import SettingsError
    from rfbump.rsu.settings import RsuSettings

    for start in ("٠٧:٠٠", "0７:00", "07:00:00"):
        with pytest.raises(SettingsError, match="HH:MM"):
            RsuSettings.from_dict({"schedule": [{"days": "mon", "start": start, "end": "09:00"}]})


@pytest.mark.parametrize(
    ("permissions", "field"),
    [({"min_zone_speed_kmh": 50.0}, "min_zone_speed_kmh"),
     ({"min_zone_speed_kmh": 12.5}, "min_zone_speed_kmh"),
     ({"max_zone_length_m": 0.0}, "max_zone_length_m")],
)  # fmt: skip
def test_an_rsu_whose_permissions_leave_no_setting_is_refused(
    client, api, permissions: dict, field: str
) -> None:
    admin = api.login()
    r = client.post("/api/v1/rsus", json={"id": 3, "name": "x", **permissions}, headers=admin)
    assert r.status_code == 422, r.text
    assert r.json()["detail"]["field"] == field
    assert client.get("/api/v1/rsus/3", headers=admin).status_code == 404


def test_an_rsu_gets_first_settings_within_its_permissions(client, api) -> None:
    admin = api.login()
    api.add_rsu(admin, 4, min_zone_speed_kmh=9.7, max_zone_length_m=12.34)
    desired = client.get("/api/v1/rsus/4/desired", headers=admin).json()
    assert (desired["zone_speed_kmh"], desired["zone_length_m"]) == (10.0, 12.3)
    # and every later change is checked against the same permissions, so one can pass
    change = {**SETTINGS, "zone_speed_kmh": 11.0, "zone_length_m": 12.0}
    assert client.put("/api/v1/rsus/4/desired", json=change, headers=admin).status_code == 200


@pytest.mark.parametrize(
    ("field", "value"),
    [("zone_speed_kmh", "6"), ("zone_speed_kmh", True), ("zone_length_m", "20"),
     ("enabled", "yes"), ("enabled", 1), ("enabled", "true"), ("carriageway", 90.0),
     ("carriageway", "90"), ("carriageway", True)],
)  # fmt: skip
def test_settings_are_not_coerced(client, api, field: str, value: object) -> None:
    admin = api.login()
    api.add_rsu(admin, 1)
    r = client.put("/api/v1/rsus/1/desired", json={**SETTINGS, field: value}, headers=admin)
    assert r.status_code == 422, (field, value, r.text)
    assert r.json()["detail"][0]["loc"] == ["body", field]
    assert _version(client, admin) == 1


def test_a_device_report_the_agent_would_refuse_is_not_stored(client, api) -> None:
    admin = api.login()
    dev = api.device(api.add_rsu(admin, 1))
    bad = {**SETTINGS, "version": 1, "timezone": "Factory"}
    for path, body in (
        ("/api/v1/device/reported", bad),
        ("/api/v1/device/sync", {"reported": bad}),
    ):
        r = client.request("PUT" if "reported" in path else "POST", path, json=body, headers=dev)
        assert r.status_code == 422, (path, r.text)
    assert client.get("/api/v1/rsus/1/shadow", headers=admin).json()["reported"] is None


@pytest.mark.parametrize("text", ["a\x00b", "a\nb", "\ud800", "tab\there"])
def test_text_with_control_characters_or_lone_surrogates_is_refused(client, api, text: str) -> None:
    admin = api.login()
    body = json.dumps({"id": 5, "name": text})  # ASCII JSON: a lone surrogate as \ud800
    raw = {**admin, "content-type": "application/json"}
    r = client.post("/api/v1/rsus", content=body, headers=raw)
    assert r.status_code == 422, r.text
    body = json.dumps({"username": text, "password": "x"})
    r = client.post(
        "/api/v1/auth/login", content=body, headers={"content-type": "application/json"}
    )
    assert r.status_code == 422, r.text
    if text != "\ud800":  # (a query string is bytes: no lone surrogate gets there)
        for path, param in (("/api/v1/audit", "target"), ("/api/v1/rsus", "q")):
            r = client.get(path, params={param: text}, headers=admin)
            assert r.status_code == 422, (path, r.text)


def test_bodies_over_the_limit_are_413_before_they_are_read(make_client) -> None:
    client = make_client(max_body_bytes=65536, max_login_body_bytes=2048)
    r = client.post("/api/v1/auth/login", content=b'{"username": "' + b"a" * 5000 + b'"}',
                    headers={"content-type": "application/json"})  # fmt: skip
    assert r.status_code == 413
    assert "larger than 2048 bytes" in r.text

    def chunks():  # no Content-Length: counted as it arrives
        for _ in range(100):
            yield b" " * 1024

    r = client.post("/api/v1/device/sync", content=chunks(),
                    headers={"content-type": "application/json"})  # fmt: skip
    assert r.status_code == 413
    assert client.get("/health").status_code == 200


def test_a_422_never_echoes_the_input_and_lists_few_errors(client, api) -> None:
    admin = api.login()
    api.add_rsu(admin, 1)
    body = {**SETTINGS, **{f"k{i}": "x" * 100 for i in range(5000)}}  # 5,000 unknown keys
    r = client.put("/api/v1/rsus/1/desired", json=body, headers=admin)
    assert r.status_code == 422
    assert len(r.content) < 5000
    detail = r.json()["detail"]
    assert len(detail) == 21
    assert detail[-1] == {"loc": [], "msg": "and 4980 more", "type": "more_errors"}


def test_deeply_nested_json_is_a_4xx(client, api) -> None:
    admin = api.login()
    for body in (b"[" * 100_000 + b"]" * 100_000, b'{"a":' * 50_000 + b"1" + b"}" * 50_000):
        r = client.post("/api/v1/rsus", content=body,
                        headers={**admin, "content-type": "application/json"})  # fmt: skip
        assert 400 <= r.status_code < 500, r.status_code


def test_dashboard_pages_carry_a_content_security_policy(client, api) -> None:
    _browser_login(client)
    for path in ("/login", "/"):
        csp = client.get(path).headers["content-security-policy"]
        assert "script-src 'self'" in csp
        assert "unsafe-inline" not in csp
        assert "frame-ancestors 'none'" in csp
    page = client.get("/")
    assert "<script>" not in page.text
    assert "style=" not in page.text
    assert client.get("/static/dashboard.js").status_code == 200
    assert client.get("/static/nothing.js").status_code == 404


def test_a_non_ascii_csrf_or_device_token_is_refused_not_a_500(client, api) -> None:
    """Found by the hostile form run: hmac.compare_digest raises TypeError on such a str."""
    api.add_rsu(api.login(), 1)
    _browser_login(client)
    r = client.post("/rsus/1/settings", data={**SETTINGS_FORM, "csrf": "٣" * 64})
    assert r.status_code == 403
    client.get("/login")
    r = client.post("/login", data={"username": "admin", "password": "x", "csrf": "é"})
    assert r.status_code == 403
    r = client.post("/api/v1/auth/login", json={"username": "admin",
                    "password": "admin-password-for-tests", "device_token": "n٣.mac"})  # fmt: skip
    assert r.status_code == 200  # an unknown client, but the right password


def test_telemetry_dated_far_in_the_future_does_not_break_the_rsu_page(client, api) -> None:
    """A sample stamped in year 12522 (the API takes at_ms up to 2**62) was charted, and
    the chart's time labels raised: a 500 on the RSU's page, for every later visit."""
    admin = api.login()
    dev = api.device(api.add_rsu(admin, 1))
    for at_ms in (int(time.time() * 1000), 332_998_000_000_000, 2**62):
        sample = {"at_ms": at_ms, "battery_soc": 0.5, "solar_power_w": 1.0,
                  "consumption_w": 1.0, "beacons_sent": 1, "uptime_s": 1.0}  # fmt: skip
        r = client.post("/api/v1/device/telemetry", json={"samples": [sample]}, headers=dev)
        assert r.status_code == 200, r.text
    _browser_login(client)
    page = client.get("/rsus/1")
    assert page.status_code == 200
    assert "(1 samples)" in page.text
