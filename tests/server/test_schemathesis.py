"""schemathesis against the OpenAPI schema: no 5xx for any generated input.

Run three ways: as an admin, as an RSU device, and with no credentials at all.
The server runs on a fresh SQLite database with one RSU and some telemetry, so
generated requests meet real rows as well as missing ones.

Then the hostile run (issue 23): every operation's generated requests with a
hostile value (``hostile.py``: non-ASCII digits, NaN and infinities, huge
numbers, newline-suffixed strings, folders named as time zones, control
characters, huge, wide and deep values) put in the body, a query or path
parameter or an entity-tag header; raw bodies too deep or too large for any
parser to every operation that takes a body; and the dashboard's forms. No
answer may be a 5xx, and afterwards every stored row must be valid. Each test
prints how many cases it ran.
"""

from __future__ import annotations

import json
import pathlib
from collections.abc import Iterator
from typing import Any
from urllib.parse import quote

import pytest

schemathesis = pytest.importorskip("schemathesis")
from fastapi.testclient import TestClient  # noqa: E402
from hostile import (  # noqa: E402
    assert_nothing_invalid_stored,
    form_values,
    mutated,
    raw_bodies,
)
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from schemathesis.core import NOT_SET  # noqa: E402

from rfbump.server.app import create_app  # noqa: E402
from rfbump.server.config import load_settings  # noqa: E402

ADMIN_PASSWORD = "admin-password-for-tests"


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    db = pathlib.Path(tmp_path_factory.mktemp("schemathesis")) / "server.db"
    cfg = load_settings(
        database_url=f"sqlite:///{db}",
        admin_password=ADMIN_PASSWORD,
        argon2_time_cost=1,
        argon2_memory_kib=8192,
        login_max_failures=1000,
        login_max_failures_per_address=100_000,
    )
    app = create_app(cfg)
    with TestClient(app) as client:  # runs the migrations and creates the admin
        r = client.post(
            "/api/v1/auth/login", json={"username": "admin", "password": ADMIN_PASSWORD}
        )
        admin = {"Authorization": f"Bearer {r.json()['access_token']}"}
        r = client.post("/api/v1/rsus", json={"id": 1, "name": "km 1"}, headers=admin)
        device = {"Authorization": f"Bearer {r.json()['credential']}"}
        sample = {"at_ms": 1000, "battery_soc": 0.5, "solar_power_w": 1.0,
                  "consumption_w": 1.0, "beacons_sent": 1, "uptime_s": 1.0}  # fmt: skip
        client.post("/api/v1/device/telemetry", json={"samples": [sample]}, headers=device)
        schema = schemathesis.openapi.from_asgi("/openapi.json", app, headers=admin)
        yield {"schema": schema, "admin": admin, "device": device, "none": {}, "client": client}


_SETTINGS = settings(
    max_examples=12, deadline=None, suppress_health_check=list(HealthCheck), database=None
)


def _operations(schema: Any) -> list[Any]:
    ops = [result.ok() for result in schema.get_all_operations()]
    assert len(ops) >= 18
    return ops


@pytest.mark.parametrize("who", ["admin", "device", "none"])
def test_no_server_error(served: dict[str, Any], who: str) -> None:
    """Every operation, generated inputs, as ``who``: never a 5xx."""
    headers = served[who]
    seen: dict[int, int] = {}
    for op in _operations(served["schema"]):

        @_SETTINGS
        @given(case=op.as_strategy())
        def run(case: Any) -> None:
            response = case.call(headers=headers)
            seen[response.status_code] = seen.get(response.status_code, 0) + 1
            assert response.status_code < 500, (case.method, case.path, response.text[:300])
            if who == "none" and case.path not in ("/health", "/api/v1/auth/login"):
                assert response.status_code in (401, 422), (case.method, case.path)

        run()
    # The run really reached the server, and (with credentials) got past authentication.
    assert sum(seen.values()) >= 50
    if who != "none":
        assert any(200 <= code < 300 for code in seen), seen


# --- the hostile run (issue 23) -------------------------------------------------------------

_HOSTILE = settings(
    max_examples=15, deadline=None, suppress_health_check=list(HealthCheck), database=None
)


def _restore_admin(client: TestClient) -> dict[str, str]:
    """Undo what a hostile case may have done to the admin (a new password, a logout, a
    throttle), straight in the database, and log in again: the next case runs as admin."""
    from sqlalchemy import delete, select, update

    from rfbump.server import security, services
    from rfbump.server.models import LoginThrottle, User

    with client.app.state.sessionmaker() as db:
        if db.scalar(select(User.id).where(User.username == "admin")) is None:  # deleted
            services.create_user(db, "admin", ADMIN_PASSWORD, "admin", "test", (1, 8192))
        db.execute(
            update(User)
            .where(User.username == "admin")
            .values(role="admin", disabled=False,
                    password_hash=security.hash_password(ADMIN_PASSWORD, (1, 8192)))
        )  # fmt: skip
        db.execute(delete(LoginThrottle))
        db.commit()
    r = client.post("/api/v1/auth/login", json={"username": "admin", "password": ADMIN_PASSWORD})
    assert r.status_code == 200, r.text
    return {"Authorization": f"Bearer {r.json()['access_token']}"}


def _keep_credentials(served: dict[str, Any]) -> None:
    """After a case: if it ended the admin's token or replaced the device's credential
    (logout, a password reset, a rotation), get working ones, so coverage does not decay."""
    client: TestClient = served["client"]
    if client.get("/api/v1/me", headers=served["admin"]).status_code != 200:
        served["admin"] = _restore_admin(client)
    if client.get("/api/v1/device/settings", headers=served["device"]).status_code == 401:
        r = client.post("/api/v1/rsus/1/credential", headers=served["admin"])
        served["device"] = {"Authorization": f"Bearer {r.json()['credential']}"}


def _report(capsys: pytest.CaptureFixture[str], what: str, seen: dict[int, int]) -> None:
    with capsys.disabled():
        codes = ", ".join(f"{code}: {n}" for code, n in sorted(seen.items()))
        print(f"\n{what}: {sum(seen.values())} cases, no 5xx ({codes})")


def _header_bytes(text: str) -> bytes:
    try:
        return text.encode("latin-1")
    except UnicodeEncodeError:
        return text.encode("utf-8", "surrogatepass")


def _send(client: TestClient, case: Any, headers: dict[str, Any], body: Any) -> Any:
    content = None
    if body is not NOT_SET:
        content = body if isinstance(body, bytes) else json.dumps(body).encode()
        headers = {**headers, "content-type": "application/json"}
    return client.request(
        case.method, case.formatted_path, params=case.query or None, headers=headers,
        content=content,
    )  # fmt: skip


@st.composite
def _hostile_request(draw: st.DrawFn, case: Any) -> tuple[Any, dict[str, Any], Any]:
    """The generated ``case`` with one hostile part: its body, a parameter, or a header."""
    body = case.body
    where = draw(st.sampled_from(["body", "query", "path", "header"]))
    headers: dict[str, Any] = {}
    if where == "body" and body is not NOT_SET:
        body = draw(mutated(body))
    elif where == "query" and case.query:
        key = draw(st.sampled_from(sorted(case.query)))
        value = draw(form_values().filter(lambda v: len(v) < 4000))  # a URL: no lone surrogate
        case.query = {**case.query, key: value}
    elif where == "path" and case.path_parameters:
        key = draw(st.sampled_from(sorted(case.path_parameters)))
        value = draw(st.sampled_from(["²", "1²", "٣", "1\n", "1e400", "NaN", "-0", "9" * 400]))
        case.path_parameters = {**case.path_parameters, key: quote(value, safe="")}
    else:
        name = draw(st.sampled_from(["If-Match", "If-None-Match"]))
        tag = draw(st.sampled_from(['"v²"', 'W/"v١"', '"v1"\t', "v" + "9" * 40, '"v-1"', "*"]))
        headers[name] = _header_bytes(tag)
    return case, headers, body


@pytest.mark.parametrize("who", ["admin", "device", "none"])
def test_hostile_values_through_every_operation(
    served: dict[str, Any], who: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """Every operation, generated requests with one hostile part each: never a 5xx."""
    client: TestClient = served["client"]
    seen: dict[int, int] = {}
    own = {"all": 0, "past": 0}
    for op in _operations(served["schema"]):

        @_HOSTILE
        @given(case=op.as_strategy(), data=st.data())
        def run(case: Any, data: st.DataObject) -> None:
            case, headers, body = data.draw(_hostile_request(case))
            response = _send(client, case, {**headers, **served[who]}, body)
            seen[response.status_code] = seen.get(response.status_code, 0) + 1
            assert response.status_code < 500, (
                case.method,
                case.formatted_path,
                response.text[:300],
            )
            if (who == "device") == case.path.startswith("/api/v1/device"):
                own["all"] += 1
                own["past"] += response.status_code not in (401, 403)
            _keep_credentials(served)

        run()
    assert sum(seen.values()) >= 300
    if who != "none":  # on the principal's own operations, past authentication, into the checks
        assert own["past"] > own["all"] / 2, own
    assert_nothing_invalid_stored(client.app.state.engine)
    _report(capsys, f"hostile values as {who}", seen)


def test_hostile_raw_bodies_to_every_operation_that_takes_one(
    served: dict[str, Any], capsys: pytest.CaptureFixture[str]
) -> None:
    """Nesting past every recursion limit, bodies past the size limit, invalid UTF-8, ..."""
    client: TestClient = served["client"]
    seen: dict[int, int] = {}
    ops = [op for op in _operations(served["schema"]) if "requestBody" in op.definition.raw]
    assert len(ops) >= 10
    for op in ops:
        headers = served["device"] if op.path.startswith("/api/v1/device") else served["admin"]
        _raw_bodies_run(client, op, headers, seen)()
    assert_nothing_invalid_stored(client.app.state.engine)
    _report(capsys, "hostile raw bodies", seen)


def _raw_bodies_run(
    client: TestClient, op: Any, headers: dict[str, str], seen: dict[int, int]
) -> Any:
    @settings(max_examples=6, deadline=None, suppress_health_check=list(HealthCheck),
              database=None)  # fmt: skip
    @given(case=op.as_strategy(), body=raw_bodies())
    def run(case: Any, body: bytes) -> None:
        response = _send(client, case, dict(headers), body)
        seen[response.status_code] = seen.get(response.status_code, 0) + 1
        assert response.status_code < 500, (op.path, response.status_code, response.text[:200])

    return run


def _session(client: TestClient) -> str:
    """Log the client in through the form; the CSRF token of its pages."""
    import re

    page = client.get("/login")
    nonce = re.search(r'name="csrf" value="([^"]+)"', page.text).group(1)  # type: ignore[union-attr]
    r = client.post("/login", data={"username": "admin", "password": ADMIN_PASSWORD,
                                    "csrf": nonce}, follow_redirects=False)  # fmt: skip
    assert r.status_code == 303, r.text
    page = client.get("/")
    return re.search(r'name="csrf" value="([^"]+)"', page.text).group(1)  # type: ignore[union-attr]


_FORM_FIELDS = {
    "/rsus/1/settings": ["enabled", "zone_speed_kmh", "zone_length_m", "zone_offset_m",
                         "carriageway", "timezone", "version", "w_0_mon", "w_0_start",
                         "w_0_end", "w_1٣_start", "zone_lat_deg", "zone_lon_deg",
                         "rsu_lat_deg", "rsu_lon_deg", "marker_enabled", "marker_distance_m",
                         "marker_rate_hz"],
    "/users": ["username", "password", "role"],
    "/users/1/role": ["role"],
    "/users/1/password": ["password"],
    "/users/99/delete": ["csrf"],
    "/login": ["username", "password", "csrf"],
}  # fmt: skip
_FORM_OK = {"enabled": "on", "zone_speed_kmh": "8", "zone_length_m": "20", "zone_offset_m": "80",
            "carriageway": "90", "timezone": "Africa/Lagos", "w_0_mon": "on",
            "w_0_start": "07:00", "w_0_end": "09:00", "username": "olu",
            "password": "olu-password", "role": "viewer", "zone_lat_deg": "6.6546686",
            "zone_lon_deg": "3.4043228", "rsu_lat_deg": "6.6547", "rsu_lon_deg": "3.4036",
            "marker_enabled": "on", "marker_distance_m": "150",
            "marker_rate_hz": "100"}  # fmt: skip


def _forms_for_this_database(client: TestClient) -> dict[str, list[str]]:
    """The forms' paths for the database as the earlier tests left it.

    The schema-driven tests before this one may have deleted the admin (then
    re-created under a new id) or RSU 1: the forms then aim at the admin's id as
    it is now and at an RSU 1 made again, so that their values reach the checks
    instead of a 404.
    """
    from sqlalchemy import select

    from rfbump.server.models import User

    headers = _restore_admin(client)
    if client.get("/api/v1/rsus/1", headers=headers).status_code == 404:
        r = client.post("/api/v1/rsus", json={"id": 1, "name": "km 1"}, headers=headers)
        assert r.status_code == 201, r.text
    with client.app.state.sessionmaker() as db:
        admin_id = db.scalar(select(User.id).where(User.username == "admin"))
    return {p.replace("/users/1/", f"/users/{admin_id}/"): f for p, f in _FORM_FIELDS.items()}


def test_hostile_values_through_the_dashboards_forms(
    served: dict[str, Any], capsys: pytest.CaptureFixture[str]
) -> None:
    """Every form of the dashboard, each field hostile in turn: never a 5xx, nothing invalid
    stored (the session and its CSRF token are real, so the values reach the checks)."""
    client = TestClient(served["client"].app, base_url="https://testserver")
    forms = _forms_for_this_database(client)
    nonlocal_csrf = [_session(client)]
    seen: dict[int, int] = {}

    # Derandomized: the same 150 cases each run (a random draw let the cases that
    # reach the forms' checks fall below the floor below now and then).
    @settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck),
              database=None, derandomize=True)  # fmt: skip
    @given(
        path=st.sampled_from(sorted(forms)),
        hostile=st.dictionaries(st.sampled_from(sorted({f for v in _FORM_FIELDS.values()
                                                        for f in v})), form_values(),
                                min_size=1, max_size=3),
    )  # fmt: skip
    def run(path: str, hostile: dict[str, str]) -> None:
        fields = {k: v for k, v in _FORM_OK.items() if k in forms[path] or path != "/login"}
        form = {**fields, "csrf": nonlocal_csrf[0], **hostile}
        if path == "/login":
            client.get("/login")
        r = client.post(path, data=form, follow_redirects=False)
        seen[r.status_code] = seen.get(r.status_code, 0) + 1
        assert r.status_code < 500, (path, r.text[:300])
        if client.get("/", follow_redirects=False).status_code != 200:  # the session ended
            _restore_admin(client)
            nonlocal_csrf[0] = _session(client)

    run()
    assert sum(n for code, n in seen.items() if code in (200, 303, 409, 422)) > 50, seen
    assert_nothing_invalid_stored(client.app.state.engine)
    _report(capsys, "hostile dashboard forms", seen)
