"""Fixtures of the server tests: a real PostgreSQL server started by the suite, and apps.

Every test that takes ``db_url`` runs twice: against a fresh SQLite file and
against a fresh PostgreSQL database (a copy of a migrated template database,
dropped afterwards), so each test is isolated. The PostgreSQL server is
Debian's ``postgresql`` (installed by ``make system-deps``), started once per
session in a temporary directory on a free loopback port.
"""

from __future__ import annotations

import itertools
import os
import pathlib
import sys
from collections.abc import Callable, Iterator
from typing import Any

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))  # web_support

pytest.importorskip("fastapi", reason="the server extra is not installed (pip install .[server])")

from fastapi.testclient import TestClient

from rfbump.server.app import create_app
from rfbump.server.config import ServerSettings, load_settings

ADMIN_PASSWORD = "admin-password-for-tests"
TEMPLATE_DB = "rfbump_template"
_counter = itertools.count()


@pytest.fixture(scope="session")
def pg() -> Iterator[Any]:
    """The session's PostgreSQL server, with a migrated template database."""
    from rfbump.errors import BackendUnavailableError
    from rfbump.server.db import make_engine, upgrade
    from rfbump.server.pgcluster import TempPostgres

    try:
        server = TempPostgres()
    except BackendUnavailableError as exc:
        if os.environ.get("CI"):
            raise
        pytest.skip(f"PostgreSQL TESTS SKIPPED: {exc}")
    server.start()
    engine = make_engine(server.create_database(TEMPLATE_DB))
    upgrade(engine)
    engine.dispose()
    yield server
    server.stop()


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def db_url(request: pytest.FixtureRequest, tmp_path: pathlib.Path) -> Iterator[str]:
    """A fresh, migrated database: SQLite file or PostgreSQL database."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'server.db'}"
        return
    server = request.getfixturevalue("pg")
    name = f"t{os.getpid()}_{next(_counter)}"
    url = server.create_database(name, template=TEMPLATE_DB)
    yield url
    server.drop_database(name)


@pytest.fixture
def sqlite_url(tmp_path: pathlib.Path) -> str:
    """A fresh SQLite database file URL."""
    return f"sqlite:///{tmp_path / 'server.db'}"


def settings_for(url: str, **overrides: Any) -> ServerSettings:
    """Test settings: the given database, a known admin password, cheap argon2.

    The hashes are real argon2id, at the smallest cost the settings allow, so the
    suite does not spend minutes hashing on a 2-core machine.
    """
    base = {"argon2_time_cost": 1, "argon2_memory_kib": 8192, **overrides}
    return load_settings(database_url=url, admin_password=ADMIN_PASSWORD, **base)


@pytest.fixture
def make_client(db_url: str) -> Iterator[Callable[..., TestClient]]:
    """Factory of TestClients (running the app's lifespan) on the test's database."""
    clients: list[TestClient] = []

    def make(**overrides: Any) -> TestClient:
        app = create_app(settings_for(db_url, **overrides))
        client = TestClient(app, base_url="https://testserver")
        client.__enter__()
        clients.append(client)
        return client

    yield make
    for c in clients:
        c.__exit__(None, None, None)


@pytest.fixture
def client(make_client: Callable[..., TestClient]) -> TestClient:
    """A client of a fresh server."""
    return make_client()


class Api:
    """Helpers on one client: log in, add users and RSUs."""

    def __init__(self, client: TestClient) -> None:
        self.client = client

    def login(self, username: str = "admin", password: str = ADMIN_PASSWORD) -> dict[str, str]:
        """Bearer headers of a user."""
        r = self.client.post(
            "/api/v1/auth/login", json={"username": username, "password": password}
        )
        assert r.status_code == 200, r.text
        return {"Authorization": f"Bearer {r.json()['access_token']}"}

    def add_rsu(self, admin: dict[str, str], rsu_id: int = 1, **fields: Any) -> str:
        """Create an RSU; return its device credential."""
        body = {"id": rsu_id, "name": f"RSU {rsu_id}", "road": "Lagos-Ibadan Expressway", **fields}
        r = self.client.post("/api/v1/rsus", json=body, headers=admin)
        assert r.status_code == 201, r.text
        return str(r.json()["credential"])

    def add_user(self, admin: dict[str, str], name: str, role: str) -> dict[str, str]:
        """Create a user and log in as it."""
        r = self.client.post(
            "/api/v1/users",
            json={"username": name, "password": f"{name}-password", "role": role},
            headers=admin,
        )
        assert r.status_code == 201, r.text
        return self.login(name, f"{name}-password")

    @staticmethod
    def device(credential: str) -> dict[str, str]:
        """Bearer headers of an RSU device."""
        return {"Authorization": f"Bearer {credential}"}


@pytest.fixture
def api(client: TestClient) -> Api:
    """Helpers on the test's client."""
    return Api(client)


class LiveServer:
    """``rfbump serve`` in a subprocess on a free loopback port."""

    def __init__(self, db_url: str, workdir: pathlib.Path, **env: str) -> None:
        from rfbump.server.pgcluster import free_port

        self.db_url = db_url
        self.workdir = workdir
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.env = {
            **os.environ,
            "RFBUMP_ADMIN_PASSWORD": ADMIN_PASSWORD,
            "RFBUMP_ARGON2_TIME_COST": "1",
            "RFBUMP_ARGON2_MEMORY_KIB": "8192",
            **env,
        }
        self.proc: Any = None
        self.log = workdir / f"server-{self.port}.log"

    def start(self) -> LiveServer:
        import subprocess
        import sys

        import httpx

        from rfbump.server.pgcluster import wait_for_port

        self.proc = subprocess.Popen(
            [sys.executable, "-m", "rfbump", "serve", "--port", str(self.port),
             "--database-url", self.db_url, "--log-level", "warning"],
            cwd=self.workdir, env=self.env, stdout=self.log.open("ab"), stderr=subprocess.STDOUT,
        )  # fmt: skip
        wait_for_port("127.0.0.1", self.port, 60)
        for _ in range(200):
            try:
                if httpx.get(self.url + "/health", timeout=2).status_code in (200, 503):
                    return self
            except httpx.TransportError:
                pass
            import time

            time.sleep(0.05)
        raise RuntimeError(f"server did not come up: {self.log.read_text()[-2000:]}")

    def kill(self) -> None:
        import signal

        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except Exception:
                self.kill()

    def admin_headers(self) -> dict[str, str]:
        import httpx

        r = httpx.post(
            self.url + "/api/v1/auth/login",
            json={"username": "admin", "password": ADMIN_PASSWORD},
            timeout=10,
        )
        r.raise_for_status()
        return {"Authorization": f"Bearer {r.json()['access_token']}"}


@pytest.fixture
def live_server(db_url: str, tmp_path: pathlib.Path) -> Iterator[LiveServer]:
    """A running ``rfbump serve`` on the test's database."""
    server = LiveServer(db_url, tmp_path).start()
    yield server
    server.stop()


@pytest.fixture
def live_server_factory(tmp_path: pathlib.Path) -> Iterator[Callable[..., LiveServer]]:
    """Start servers on a given database URL; all stopped at the end."""
    servers: list[LiveServer] = []

    def make(db_url: str, **env: str) -> LiveServer:
        s = LiveServer(db_url, tmp_path, **env).start()
        servers.append(s)
        return s

    yield make
    for s in servers:
        s.stop()
