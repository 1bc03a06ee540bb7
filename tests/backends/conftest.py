"""Fixtures of the GNSS backends' tests: real receiver data, a scripted gpsd, waiting."""

from __future__ import annotations

import pathlib
import queue
import socket
import threading
import time
from collections.abc import Callable, Iterator

import pytest

DATA = pathlib.Path(__file__).parent / "data" / "gnss"


def load_groups(path: pathlib.Path) -> dict[str, list[str]]:
    """``[name]`` groups of a data file, its ``#`` comments and blank lines left out."""
    groups: dict[str, list[str]] = {}
    current: list[str] | None = None
    for line in path.read_text(encoding="ascii").splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        if line.startswith("[") and line.endswith("]"):
            current = groups.setdefault(line[1:-1], [])
        elif current is not None:
            current.append(line)
    return groups


@pytest.fixture(scope="session")
def real_nmea() -> dict[str, list[str]]:
    """Published NMEA sentences by group (``data/gnss/real_nmea.txt``, sources credited there)."""
    return load_groups(DATA / "real_nmea.txt")


@pytest.fixture(scope="session")
def real_gpsd() -> dict[str, list[str]]:
    """Real gpsd reports by group (``data/gnss/real_gpsd.jsonl``)."""
    return load_groups(DATA / "real_gpsd.jsonl")


def wait_until(predicate: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    """Poll ``predicate`` until it holds; False if it never did within ``timeout_s``.

    The timeout only bounds a failing test; passing tests return as soon as
    the event happened.
    """
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.002)
    return predicate()


@pytest.fixture
def wait() -> Callable[..., bool]:
    """:func:`wait_until`, for the tests."""
    return wait_until


class FakeGpsd:
    """A scripted gpsd on loopback: accepts clients, records their requests, sends lines."""

    def __init__(self) -> None:
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listener.bind(("127.0.0.1", 0))
        self._listener.listen(4)
        self._listener.settimeout(0.02)
        self.port: int = self._listener.getsockname()[1]
        self.requests: list[bytes] = []
        self._accepted: queue.Queue[socket.socket] = queue.Queue()
        self._client: socket.socket | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._accept, daemon=True)
        self._thread.start()

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            conn.settimeout(5.0)
            request = b""
            try:
                while not request.endswith(b"\n"):
                    chunk = conn.recv(256)
                    if not chunk:
                        break
                    request += chunk
            except OSError:
                pass
            self.requests.append(request)
            self._accepted.put(conn)

    def client(self, timeout_s: float = 10.0) -> socket.socket:
        """The next client that connected and sent its request (waits for it)."""
        self._client = self._accepted.get(timeout=timeout_s)
        return self._client

    def send(self, data: bytes) -> None:
        """Send to the current client (the first one if none was taken yet)."""
        if self._client is None:
            self.client()
        assert self._client is not None
        self._client.sendall(data)

    def drop(self) -> None:
        """Close the current client's connection, as a restarting gpsd does."""
        if self._client is not None:
            self._client.close()
            self._client = None

    def close(self) -> None:
        self._stop.set()
        self.drop()
        self._listener.close()
        self._thread.join(timeout=5.0)
        while not self._accepted.empty():
            self._accepted.get().close()


@pytest.fixture
def fake_gpsd() -> Iterator[FakeGpsd]:
    """A :class:`FakeGpsd` on a free loopback port."""
    server = FakeGpsd()
    yield server
    server.close()
