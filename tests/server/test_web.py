"""The dashboard over HTTP (no browser): login with CSRF, cookies, fleet, settings form."""

from __future__ import annotations

from web_support import SETTINGS_FORM, _browser_login, _csrf


def test_login_sets_a_secure_httponly_session_cookie(client) -> None:
    r = _browser_login(client)
    assert r.status_code == 303
    assert r.headers["location"] == "/"
    cookie = next(h for h in r.headers.get_list("set-cookie") if h.startswith("rfbump_session="))
    flags = {part.strip().lower() for part in cookie.split(";")}
    assert "httponly" in flags
    assert "secure" in flags
    assert "samesite=lax" in flags
    assert client.get("/", follow_redirects=False).status_code == 200


def test_login_without_the_csrf_token_is_refused(client) -> None:
    client.get("/login")
    r = client.post(
        "/login",
        data={"username": "admin", "password": "admin-password-for-tests", "csrf": "forged"},
        follow_redirects=False,
    )
    assert r.status_code == 403
    assert "rfbump_session" not in r.headers.get("set-cookie", "")


def test_wrong_password_shows_an_error(client) -> None:
    r = _browser_login(client, password="wrong")
    assert r.status_code == 401
    assert "Wrong user name or password" in r.text


def test_fleet_page_shows_state_and_filters(client, api) -> None:
    admin = api.login()
    api.add_rsu(admin, 1, name="Ibadan toll gate", road="Lagos-Ibadan")
    api.add_rsu(admin, 2, name="Ojota junction", road="Ikorodu Road")
    _browser_login(client)
    page = client.get("/")
    assert "Ibadan toll gate" in page.text
    assert "Ojota junction" in page.text
    assert "Offline" in page.text
    assert "pending v1" in page.text
    filtered = client.get("/?q=ojota")
    assert "Ojota junction" in filtered.text
    assert "Ibadan toll gate" not in filtered.text


def test_settings_form_changes_desired_settings_with_csrf(client, api) -> None:
    admin = api.login()
    api.add_rsu(admin, 1)
    _browser_login(client)
    page = client.get("/rsus/1")
    assert page.status_code == 200
    form = {**SETTINGS_FORM, "csrf": _csrf(page.text)}
    r = client.post("/rsus/1/settings", data=form, follow_redirects=False)
    assert r.status_code == 303, r.text
    desired = client.get("/api/v1/rsus/1/desired", headers=admin).json()
    assert desired["version"] == 2
    assert desired["zone_speed_kmh"] == 8.0
    assert desired["schedule"] == [{"days": ["mon", "tue"], "start": "07:00", "end": "19:00"}]
    page = client.get("/rsus/1?saved=1")
    assert "Saved" in page.text
    assert "settings.desired" in page.text


def test_settings_form_without_csrf_is_403_and_changes_nothing(client, api) -> None:
    admin = api.login()
    api.add_rsu(admin, 1)
    _browser_login(client)
    r = client.post("/rsus/1/settings", data={**SETTINGS_FORM, "csrf": "x"})
    assert r.status_code == 403
    assert client.get("/api/v1/rsus/1/desired", headers=admin).json()["version"] == 1


def test_settings_form_refusal_is_422_with_the_reason(client, api) -> None:
    admin = api.login()
    api.add_rsu(admin, 1)
    _browser_login(client)
    csrf = _csrf(client.get("/rsus/1").text)
    r = client.post(
        "/rsus/1/settings", data={**SETTINGS_FORM, "zone_speed_kmh": "20", "csrf": csrf}
    )
    assert r.status_code == 422
    assert "above the near-zero maximum of 12 km/h" in r.text


def test_viewer_cannot_change_settings(client, api) -> None:
    admin = api.login()
    api.add_rsu(admin, 1)
    api.add_user(admin, "vera", "viewer")
    _browser_login(client, "vera", "vera-password")
    page = client.get("/rsus/1")
    assert "Viewers cannot change settings" in page.text
    r = client.post("/rsus/1/settings", data={**SETTINGS_FORM, "csrf": _csrf(page.text)})
    assert r.status_code == 403
