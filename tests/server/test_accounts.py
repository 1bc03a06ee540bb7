"""Accounts (issue 23): throttling that holds under concurrency and cannot lock operators
out, account management over the API, the CLI and the dashboard, bootstrap, audit."""

from __future__ import annotations

import os
import subprocess
import sys
import threading

import pytest
from sqlalchemy import update
from web_support import _browser_login, _csrf

PASSWORD = "admin-password-for-tests"


def _login(client, username: str, password: str, device: str | None = None):
    body = {"username": username, "password": password}
    if device is not None:
        body["device_token"] = device
    return client.post("/api/v1/auth/login", json=body)


def _actions(client, admin, target: str | None = None) -> list[str]:
    params = {"limit": 1000, **({"target": target} if target else {})}
    return [e["action"] for e in client.get("/api/v1/audit", params=params, headers=admin).json()]


# --- throttling ------------------------------------------------------------------------


@pytest.mark.integration
def test_simultaneous_wrong_logins_get_at_most_the_limit_of_password_checks(
    db_url, live_server_factory
) -> None:
    """30 wrong logins at once on a fresh database: 5 are checked (401), the rest refused
    unchecked (429). Before, failures were counted before the new one was recorded, without
    a lock, and 19 of 30 were checked."""
    import httpx

    server = live_server_factory(db_url, RFBUMP_LOGIN_BACKOFF_S="3600")
    barrier = threading.Barrier(30)
    codes: list[int] = []

    def attempt() -> None:
        with httpx.Client(base_url=server.url, timeout=60) as c:
            barrier.wait()
            r = c.post("/api/v1/auth/login", json={"username": "admin", "password": "wrong"})
            codes.append(r.status_code)

    threads = [threading.Thread(target=attempt) for _ in range(30)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert len(codes) == 30
    assert codes.count(401) <= 5, sorted(codes)
    assert codes.count(401) + codes.count(429) == 30, sorted(codes)


def test_failures_for_one_name_do_not_lock_out_other_users_at_that_address(client, api) -> None:
    for _ in range(5):
        assert _login(client, "ghost", "nope").status_code == 401
    assert _login(client, "ghost", "nope").status_code == 429
    assert _login(client, "admin", PASSWORD).status_code == 200  # same address, another name


def test_an_attacker_cannot_lock_out_an_operator_who_logged_in_before(make_client) -> None:
    """Behind the documented reverse proxy every client has the proxy's address."""
    client = make_client(login_backoff_s=3600.0)
    admin = {"Authorization": f"Bearer {_login(client, 'admin', PASSWORD).json()['access_token']}"}
    olu = {"username": "olu", "password": "olu-password", "role": "operator"}
    r = client.post("/api/v1/users", headers=admin, json=olu)
    assert r.status_code == 201
    first = _login(client, "olu", "olu-password")
    assert first.status_code == 200
    device = first.json()["device_token"]
    # The attacker guesses olu's password, and sprays other names from the same address.
    for name in ["olu"] * 6 + [f"user{i}" for i in range(25)]:
        assert _login(client, name, "guess").status_code in (401, 429)
    assert _login(client, "olu", "olu-password").status_code == 429  # an unknown client
    again = _login(client, "olu", "olu-password", device)
    assert again.status_code == 200, again.text
    # The device token is olu's: for another account it is worth nothing.
    assert _login(client, "admin", PASSWORD, device).status_code == 429
    # A known client's own failures still count, on its token alone.
    for _ in range(5):
        assert _login(client, "olu", "guess", device).status_code == 401
    assert _login(client, "olu", "olu-password", device).status_code == 429


def test_backoff_doubles_with_each_failure_past_the_limit_and_is_capped() -> None:
    from rfbump.server.config import load_settings
    from rfbump.server.services import backoff_s, throttle_state

    cfg = load_settings(login_backoff_s=30.0, login_max_backoff_s=900.0, login_window_s=300.0)
    assert [backoff_s(f, 5, cfg) for f in range(4, 12)] == [0, 30, 60, 120, 240, 480, 900, 900]
    t0 = 1_000_000_000
    assert throttle_state(5, t0, t0 + 10_000, 5, cfg) == (5, 20_000)  # 20 s still to wait
    assert throttle_state(5, t0, t0 + 30_000, 5, cfg) == (5, 0)  # may try once more
    assert throttle_state(5, t0, t0 + 330_001, 5, cfg) == (0, 0)  # forgotten after the window
    assert throttle_state(4, t0, t0 + 1, 5, cfg) == (4, 0)


def test_after_the_wait_one_attempt_is_checked_and_the_next_wait_is_longer(make_client) -> None:
    from rfbump.server.models import LoginThrottle

    client = make_client(login_max_failures=3, login_backoff_s=60.0)
    for _ in range(3):
        assert _login(client, "admin", "wrong").status_code == 401
    r = _login(client, "admin", PASSWORD)
    assert r.status_code == 429
    assert 55 <= int(r.headers["retry-after"]) <= 60

    def wait_over(wait_s: int) -> None:  # the last failure moved back past its wait, as time would
        with client.app.state.sessionmaker() as db:
            db.execute(update(LoginThrottle).values(last_ms=LoginThrottle.last_ms - wait_s * 1000))
            db.commit()

    wait_over(61)
    assert _login(client, "admin", "wrong").status_code == 401  # checked: the 4th failure
    r = _login(client, "admin", PASSWORD)
    assert r.status_code == 429
    assert 115 <= int(r.headers["retry-after"]) <= 120  # doubled
    wait_over(121)
    assert _login(client, "admin", PASSWORD).status_code == 200
    assert _login(client, "admin", "wrong").status_code == 401  # a success cleared the count


# --- account management -----------------------------------------------------------------


def test_admins_manage_accounts_over_the_api(client, api) -> None:
    admin = api.login()
    users = {u["username"]: u["id"] for u in client.get("/api/v1/users", headers=admin).json()}
    vera = api.add_user(admin, "vera", "viewer")
    otto = api.add_user(admin, "otto", "operator")
    ids = {u["username"]: u["id"] for u in client.get("/api/v1/users", headers=admin).json()}
    # Promote, then demote: each change ends the account's sessions.
    r = client.patch(f"/api/v1/users/{ids['vera']}", json={"role": "operator"}, headers=admin)
    assert (r.status_code, r.json()["role"]) == (200, "operator")
    assert client.get("/api/v1/me", headers=vera).status_code == 401
    vera = api.login("vera", "vera-password")
    assert client.get("/api/v1/me", headers=vera).json()["role"] == "operator"
    # Disable: no login, no session.
    r = client.patch(f"/api/v1/users/{ids['otto']}", json={"disabled": True}, headers=admin)
    assert r.json()["disabled"] is True
    assert client.get("/api/v1/me", headers=otto).status_code == 401
    assert _login(client, "otto", "otto-password").status_code == 401
    client.patch(f"/api/v1/users/{ids['otto']}", json={"disabled": False}, headers=admin)
    assert _login(client, "otto", "otto-password").status_code == 200
    # Reset a password: the old one stops working.
    r = client.put(f"/api/v1/users/{ids['otto']}/password", json={"password": "otto-new-pw"},
                   headers=admin)  # fmt: skip
    assert r.status_code == 204
    assert _login(client, "otto", "otto-password").status_code == 401
    assert _login(client, "otto", "otto-new-pw").status_code == 200
    # Delete.
    assert client.delete(f"/api/v1/users/{ids['otto']}", headers=admin).status_code == 204
    assert client.delete(f"/api/v1/users/{ids['otto']}", headers=admin).status_code == 404
    assert _login(client, "otto", "otto-new-pw").status_code == 401
    # Non-admins manage nothing.
    assert client.patch(f"/api/v1/users/{users['admin']}", json={"disabled": True},
                        headers=vera).status_code == 403  # fmt: skip
    actions = _actions(client, admin)
    for action in ("user.create", "user.update", "user.password_reset", "user.delete"):
        assert action in actions


def test_the_last_enabled_admin_stays(client, api) -> None:
    admin = api.login()
    me = client.get("/api/v1/me", headers=admin).json()["id"]
    for method, body in (("PATCH", {"disabled": True}), ("PATCH", {"role": "viewer"}),
                         ("DELETE", None)):  # fmt: skip
        r = client.request(method, f"/api/v1/users/{me}", json=body, headers=admin)
        assert r.status_code == 409, r.text
        assert "last enabled admin" in r.json()["detail"]
    assert client.get("/api/v1/me", headers=admin).json()["role"] == "admin"
    api.add_user(admin, "ada", "admin")
    assert (
        client.patch(f"/api/v1/users/{me}", json={"role": "viewer"}, headers=admin).status_code
        == 200
    )


def test_users_change_their_own_password(client, api) -> None:
    admin = api.login()
    vera = api.add_user(admin, "vera", "viewer")
    other_session = api.login("vera", "vera-password")
    body = {"current_password": "wrong", "new_password": "vera-new-password"}
    assert client.put("/api/v1/me/password", json=body, headers=vera).status_code == 403
    body["current_password"] = "vera-password"
    assert client.put("/api/v1/me/password", json=body, headers=vera).status_code == 204
    assert client.get("/api/v1/me", headers=vera).status_code == 200  # this session stays
    assert client.get("/api/v1/me", headers=other_session).status_code == 401
    assert _login(client, "vera", "vera-new-password").status_code == 200


def test_logins_failures_logouts_and_refusals_are_audited(client, api) -> None:
    admin = api.login()
    vera = api.add_user(admin, "vera", "viewer")
    assert _login(client, "vera", "wrong").status_code == 401
    assert _login(client, "nobody", "wrong").status_code == 401
    assert client.put("/api/v1/rsus/1/desired", json={}, headers=vera).status_code in (403, 422)
    assert client.get("/api/v1/users", headers=vera).status_code == 403
    assert client.get("/api/v1/rsus", headers={"Authorization": "Bearer forged"}).status_code == 401
    assert client.post("/api/v1/auth/logout", headers=vera).status_code == 204
    entries = client.get("/api/v1/audit", params={"limit": 1000}, headers=admin).json()
    by_action: dict[str, list[dict]] = {}
    for e in entries:
        by_action.setdefault(e["action"], []).append(e)
    assert {e["target"] for e in by_action["auth.login"]} >= {"user:admin", "user:vera"}
    failed = {e["target"]: e["after"]["reason"] for e in by_action["auth.login_failed"]}
    assert failed == {"user:vera": "wrong password", "user:nobody": "no such user"}
    assert [e["actor"] for e in by_action["auth.logout"]] == ["vera"]
    refused = {
        (e["actor"], e["target"], e["after"]["status"]) for e in by_action["request.refused"]
    }
    assert ("vera", "GET /api/v1/users", 403) in refused
    assert ("anonymous", "GET /api/v1/rsus", 401) in refused


def test_refusals_written_to_the_audit_log_are_bounded(make_client) -> None:
    client = make_client(audit_refusals_per_min=3)
    for _ in range(10):
        client.get("/api/v1/rsus", headers={"Authorization": "Bearer forged"})
    admin = {"Authorization": f"Bearer {_login(client, 'admin', PASSWORD).json()['access_token']}"}
    actions = _actions(client, admin)
    assert actions.count("request.refused") == 3


# --- the dashboard's Users page ---------------------------------------------------------


def test_the_users_page_creates_disables_resets_and_deletes(client, api) -> None:
    admin = api.login()
    _browser_login(client)
    page = client.get("/users")
    assert page.status_code == 200
    csrf = _csrf(page.text)
    r = client.post("/users", data={"username": "olu", "password": "olu-password",
                                    "role": "operator", "csrf": csrf})  # fmt: skip
    assert r.status_code == 200
    assert "Created operator olu." in r.text
    olu = next(
        u for u in client.get("/api/v1/users", headers=admin).json() if u["username"] == "olu"
    )
    base = f"/users/{olu['id']}"
    assert client.post(f"{base}/disable", data={"csrf": csrf}).status_code == 200
    assert _login(client, "olu", "olu-password").status_code == 401
    assert client.post(f"{base}/enable", data={"csrf": csrf}).status_code == 200
    r = client.post(f"{base}/password", data={"password": "short", "csrf": csrf})
    assert r.status_code == 422
    r = client.post(f"{base}/password", data={"password": "olu-new-password", "csrf": csrf})
    assert "New password set for olu" in r.text
    assert _login(client, "olu", "olu-new-password").status_code == 200
    r = client.post(f"{base}/role", data={"role": "superuser", "csrf": csrf})
    assert r.status_code == 422
    assert client.post(f"{base}/delete", data={"csrf": "forged"}).status_code == 403
    assert client.post(f"{base}/delete", data={"csrf": csrf}).status_code == 200
    assert "olu" not in [u["username"] for u in client.get("/api/v1/users", headers=admin).json()]
    me = next(
        u for u in client.get("/api/v1/users", headers=admin).json() if u["username"] == "admin"
    )
    r = client.post(f"/users/{me['id']}/delete", data={"csrf": csrf})
    assert r.status_code == 409
    assert "last enabled admin" in r.text


def test_only_admins_see_the_users_page(client, api) -> None:
    api.add_user(api.login(), "otto", "operator")
    _browser_login(client, "otto", "otto-password")
    assert client.get("/users").status_code == 403
    csrf = _csrf(client.get("/").text)
    r = client.post("/users", data={"username": "x", "password": "xxxxxxxx", "role": "admin",
                                    "csrf": csrf})  # fmt: skip
    assert r.status_code == 403


def test_a_dashboard_login_remembers_the_browser(client, api) -> None:
    r = _browser_login(client)
    cookie = next(h for h in r.headers.get_list("set-cookie") if h.startswith("rfbump_device="))
    assert "httponly" in cookie.lower()
    assert "path=/login" in cookie.lower()
    client.cookies.delete("rfbump_session")
    for i in range(25):  # others fail from this address (a reverse proxy's)
        _login(client, f"user{i}", "guess")
    assert _browser_login(client).status_code == 303  # this browser logged in before


# --- bootstrap: a production server with no account --------------------------------------


@pytest.mark.integration
def test_a_production_server_with_no_account_says_how_to_create_one(
    sqlite_url, tmp_path, live_server_factory
) -> None:
    import httpx

    env = {"RFBUMP_MODE": "production", "RFBUMP_SECRET_KEY": "k" * 40, "RFBUMP_ADMIN_PASSWORD": ""}
    server = live_server_factory(sqlite_url, **env)
    assert httpx.get(server.url + "/health", timeout=10).status_code == 200
    log = server.log.read_text()
    assert "no account exists yet" in log
    assert "rfbump user add NAME --role admin" in log
    cli_env = {**os.environ, "RFBUMP_ARGON2_TIME_COST": "1", "RFBUMP_ARGON2_MEMORY_KIB": "8192"}
    for name, role in (("ada", "admin"), ("otto", "operator"), ("vera", "viewer")):
        r = subprocess.run(
            [sys.executable, "-m", "rfbump", "user", "add", name, "--role", role,
             "--password-file", "-", "--database-url", sqlite_url],
            input=f"{name}-password\n", capture_output=True, text=True, timeout=60,
            env=cli_env, check=False,
        )  # fmt: skip
        assert r.returncode == 0, r.stderr
        assert f"created {role} '{name}'" in r.stdout
    for name, role in (("ada", "admin"), ("otto", "operator"), ("vera", "viewer")):
        r = httpx.post(server.url + "/api/v1/auth/login", timeout=10,
                       json={"username": name, "password": f"{name}-password"})  # fmt: skip
        assert (r.status_code, r.json().get("role")) == (200, role), r.text
    # The CLI refuses what the API refuses, in one line.
    r = subprocess.run(
        [sys.executable, "-m", "rfbump", "user", "delete", "ada", "--database-url", sqlite_url],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert r.returncode == 2
    assert "last enabled admin" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    r = subprocess.run(
        [sys.executable, "-m", "rfbump", "user", "list", "--json", "--database-url", sqlite_url],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert [u["username"] for u in __import__("json").loads(r.stdout)] == ["ada", "otto", "vera"]
