"""The RSU agent's client of the management server.

One :class:`ServerSync` per RSU. Each :meth:`ServerSync.step` makes **one
call**, ``POST /api/v1/device/sync``, that carries what the RSU has for the
server and brings back what the server has for the RSU:

- in: the version of the desired settings the RSU holds, the settings it
  applies (only when that changed since its last sync), and a batch of
  telemetry samples from its on-disk spool (:class:`TelemetrySpool`, at most
  ``max_samples``: the oldest are dropped beyond, and counted);
- out: the desired settings, only when their version is not the RSU's (an
  unchanged sync costs the server one read), once the telemetry and the report
  are committed.

New settings are **applied atomically**: the settings file is written to a
temporary file, fsynced and renamed over the old one, and only then handed to
the agent's ``apply`` callback (which swaps them in as one object), so a crash
leaves either the old or the new settings, never a mix; the next sync reports
them. After an outage the spool is backfilled oldest first, one batch per call.
The server ignores a sample it already has, so a batch resent after a lost
acknowledgement is harmless. So a real RSU makes one request per poll interval
(the server suggests 10 s), plus one when its settings change.

The single-purpose calls (:meth:`ServerSync.poll_settings`,
:meth:`ServerSync.report`, :meth:`ServerSync.flush_telemetry`: a conditional
``GET`` of the settings, a ``PUT`` of the report, a ``POST`` of telemetry) stay
for tools and tests.

Through an outage (server or database down: network error, 5xx or 503) the
agent keeps its last settings, keeps spooling telemetry, and catches up when
the server answers again.

Credentials file (JSON, written with mode 0600 by ``rfbump rsu register``)::

    {"server": "http://127.0.0.1:8000", "rsu_id": 7, "credential": "rsu-7.<secret>"}
"""

from __future__ import annotations

import contextlib
import json
import os
import pathlib
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from rfbump.errors import CredentialsError, SettingsError, SyncError
from rfbump.rsu.settings import RsuSettings, atomic_write_bytes

SETTINGS_FILE = "server-settings.json"
SPOOL_FILE = "telemetry-spool.jsonl"


def atomic_write_text(path: pathlib.Path, text: str) -> None:
    """Write ``text`` atomically and durably (the file is created with mode 0600)."""
    atomic_write_bytes(path, text.encode("utf-8"))


@dataclass(frozen=True)
class Credentials:
    """Where the server is and how this RSU proves who it is."""

    server: str
    rsu_id: int
    credential: str

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Credentials:
        """Read a credentials file; raise :class:`CredentialsError` naming what is wrong."""
        p = pathlib.Path(path)
        try:
            data = json.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise CredentialsError(
                f"{p}: no such credentials file (see `rfbump rsu register`)"
            ) from None
        except (OSError, json.JSONDecodeError) as exc:
            raise CredentialsError(f"{p}: not a readable JSON credentials file: {exc}") from None
        if not isinstance(data, dict):
            raise CredentialsError(f"{p}: expected a JSON object")
        for key, kind in (("server", str), ("rsu_id", int), ("credential", str)):
            if not isinstance(data.get(key), kind) or isinstance(data.get(key), bool):
                raise CredentialsError(f"{p}: {key}: missing or not a {kind.__name__}")
        if not data["credential"].startswith(f"rsu-{data['rsu_id']}."):
            raise CredentialsError(f"{p}: credential: not a credential of RSU {data['rsu_id']}")
        return cls(data["server"].rstrip("/"), data["rsu_id"], data["credential"])

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the credentials file atomically, readable by its owner only."""
        doc = {"server": self.server, "rsu_id": self.rsu_id, "credential": self.credential}
        atomic_write_text(pathlib.Path(path), json.dumps(doc, indent=2) + "\n")


class TelemetrySpool:
    """Telemetry samples waiting for the server, on disk, at most ``max_samples``.

    The spool is a JSON-lines file: appending a sample is one ``write`` and
    ``fsync``; a line cut short by a crash is ignored on reading. Removing the
    acknowledged samples, and dropping the oldest beyond the bound, rewrite the
    file atomically.
    """

    def __init__(self, path: str | os.PathLike[str], max_samples: int = 10_000) -> None:
        if max_samples < 1:
            raise SyncError(f"max_samples = {max_samples}: must be at least 1")
        self.path = pathlib.Path(path)
        self.max_samples = max_samples
        self.dropped = 0
        self._lock = threading.Lock()
        self._samples = self._read()

    def _read(self) -> list[dict[str, Any]]:
        try:
            lines = self.path.read_text(encoding="utf-8").splitlines()
        except FileNotFoundError:
            return []
        out: list[dict[str, Any]] = []
        for line in lines:
            try:
                item = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut short by a crash
            if isinstance(item, dict):
                out.append(item)
        return out[-self.max_samples :]

    def _rewrite(self) -> None:
        atomic_write_text(self.path, "".join(json.dumps(s) + "\n" for s in self._samples))

    def __len__(self) -> int:
        with self._lock:
            return len(self._samples)

    def append(self, sample: Mapping[str, Any]) -> None:
        """Add one sample (durably); drop the oldest if the spool is full."""
        with self._lock:
            self._samples.append(dict(sample))
            if len(self._samples) > self.max_samples:
                excess = len(self._samples) - self.max_samples
                self.dropped += excess
                del self._samples[:excess]
                self._rewrite()
                return
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with open(self.path, "a", encoding="utf-8") as f:
                f.write(json.dumps(dict(sample)) + "\n")
                f.flush()
                os.fsync(f.fileno())

    def peek(self, n: int) -> list[dict[str, Any]]:
        """The ``n`` oldest samples."""
        with self._lock:
            return [dict(s) for s in self._samples[:n]]

    def remove_oldest(self, n: int) -> None:
        """Forget the ``n`` oldest samples (the server acknowledged them)."""
        with self._lock:
            del self._samples[:n]
            self._rewrite()


@dataclass
class SyncStatus:
    """What the last step did (for logs and tests)."""

    online: bool = False
    settings_changed: bool = False
    applied_version: int | None = None
    reported: bool = False
    sent: int = 0
    spooled: int = 0
    error: str | None = None
    polls: int = 0
    not_modified: int = 0
    history: list[str] = field(default_factory=list)


class ServerSync:
    """The RSU's link to the management server.

    Parameters
    ----------
    credentials
        Server URL and device credential.
    state_dir
        Where the last applied settings and the telemetry spool live.
    apply
        Called with the new :class:`~rfbump.rsu.settings.RsuSettings` after they
        are safely on disk. Settings the RSU itself refuses are not applied (the
        last good ones stay in force) and the error is kept in :attr:`status`.
    max_spool
        Bound of the telemetry spool [samples].
    batch_size
        Samples per telemetry request.
    timeout_s
        Per-request timeout [s].
    auto_report
        Report new settings as applied as soon as they are on disk (the
        default). The agent's settings source turns it off and reports what the
        agent really applies (:meth:`report_later`): it may refuse settings
        its certificate does not allow.
    """

    def __init__(
        self,
        credentials: Credentials,
        state_dir: str | os.PathLike[str],
        apply: Callable[[RsuSettings], None] | None = None,
        *,
        max_spool: int = 10_000,
        batch_size: int = 500,
        timeout_s: float = 5.0,
        auto_report: bool = True,
    ) -> None:
        import httpx

        self.credentials = credentials
        self.state_dir = pathlib.Path(state_dir)
        self.state_dir.mkdir(parents=True, exist_ok=True)
        self.apply = apply
        self.batch_size = batch_size
        self.spool = TelemetrySpool(self.state_dir / SPOOL_FILE, max_spool)
        self.status = SyncStatus()
        self.poll_interval_s: float | None = None
        self._client = httpx.Client(
            base_url=credentials.server,
            headers={"Authorization": f"Bearer {credentials.credential}"},
            timeout=timeout_s,
        )
        self.auto_report = auto_report
        self._etag: str | None = None
        self._report_pending = False
        self._report_doc: dict[str, Any] | None = None
        self.settings: dict[str, Any] | None = self._load_settings()
        #: The settings in force, as the agent applies them (None before the first).
        self.rsu_settings: RsuSettings | None = None
        if self.settings is not None:
            try:
                self.rsu_settings = RsuSettings.from_dict(self.settings)
            except SettingsError:
                self.settings = None
        if self.settings is not None and auto_report:
            self._report_pending = True  # tell the server what we run after a restart

    # --- settings -----------------------------------------------------------------

    def _load_settings(self) -> dict[str, Any] | None:
        path = self.state_dir / SETTINGS_FILE
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (FileNotFoundError, json.JSONDecodeError):
            return None
        self._etag = doc.get("etag")
        settings = doc.get("settings")
        return settings if isinstance(settings, dict) else None

    def _check_answer(self, response: Any, what: str) -> None:
        if response.status_code == 401:
            raise CredentialsError(
                f"{what}: the server refused the credential of RSU {self.credentials.rsu_id}"
            )
        if response.status_code >= 500:
            detail = _detail(response)
            raise SyncError(f"{what}: server answered {response.status_code}: {detail}")
        if response.status_code >= 400:
            raise SyncError(f"{what}: server answered {response.status_code}: {_detail(response)}")

    def poll_settings(self) -> bool:
        """Fetch desired settings; apply and persist them if they changed. True if changed."""
        headers = {"If-None-Match": self._etag} if self._etag else {}
        r = self._client.get("/api/v1/device/settings", headers=headers)
        self.status.polls += 1
        interval = r.headers.get("x-poll-interval")
        if interval:
            with contextlib.suppress(ValueError):
                self.poll_interval_s = float(interval)
        if r.status_code == 304:
            self.status.not_modified += 1
            return False
        self._check_answer(r, "fetching settings")
        self._take_settings(r.json(), r.headers.get("etag"))
        return True

    def _take_settings(self, settings: Any, etag: str | None) -> None:
        """Check, persist and apply settings the server sent."""
        if not isinstance(settings, dict) or not isinstance(settings.get("version"), int):
            raise SyncError("fetching settings: the answer is not a settings document")
        etag = etag or f'"v{settings["version"]}"'
        # Settings the RSU refuses raise SettingsError: the last good stay in force,
        # and the refused version is not fetched again until the server changes it.
        try:
            parsed = RsuSettings.from_dict(settings, file="server settings")
        except SettingsError:
            self._etag = etag
            raise
        # Durable first, then in force: a crash in between re-applies the same file.
        atomic_write_text(
            self.state_dir / SETTINGS_FILE, json.dumps({"etag": etag, "settings": settings})
        )
        if self.apply is not None:
            self.apply(parsed)
        self.settings = settings
        self.rsu_settings = parsed
        self._etag = etag
        if self.auto_report:
            self._report_pending = True
            self._report_doc = None
        self.status.applied_version = settings["version"]
        self.status.history.append(f"applied v{settings['version']}")

    @property
    def held_version(self) -> int | None:
        """The desired version this RSU holds (applied, or refused), from the last ETag."""
        tag = (self._etag or "").strip('"')
        return int(tag[1:]) if tag[:1] == "v" and tag[1:].isdigit() else None

    def report_later(self, applied: Mapping[str, Any]) -> None:
        """Send ``applied`` (a settings document with its version) with the next sync."""
        self._report_doc = dict(applied)
        self._report_pending = True

    @property
    def report_pending(self) -> bool:
        """Whether the next sync carries a report."""
        return self._report_pending

    def sync(self) -> bool:
        """One ``POST /api/v1/device/sync``; True if it brought new settings (applied).

        Sends the held version, the pending report and the oldest spooled
        samples (up to ``batch_size``); forgets those once the server has them.
        """
        batch = self.spool.peek(self.batch_size)
        body: dict[str, Any] = {"desired_version": self.held_version, "telemetry": batch}
        report = self._report_doc if self._report_doc is not None else self.settings
        if self._report_pending and report is not None:
            body["reported"] = report
        r = self._client.post("/api/v1/device/sync", json=body)
        self.status.polls += 1
        self._check_answer(r, "syncing with the server")
        answer = r.json()
        if batch:
            self.spool.remove_oldest(len(batch))
            self.status.sent += len(batch)
        if "reported" in body:
            self._report_pending = False
            self._report_doc = None
            self.status.reported = True
        with contextlib.suppress(TypeError, ValueError):
            self.poll_interval_s = float(answer.get("poll_interval_s"))
        if answer.get("desired") is None:
            self.status.not_modified += 1
            return False
        self._take_settings(answer["desired"], r.headers.get("etag"))
        return True

    def report(self, applied: Mapping[str, Any] | None = None) -> None:
        """Tell the server which settings this RSU applies (default: the last fetched)."""
        doc = dict(applied) if applied is not None else self.settings
        if doc is None:
            return
        r = self._client.put("/api/v1/device/reported", json=doc)
        self._check_answer(r, "reporting settings")
        self._report_pending = False
        self.status.reported = True

    # --- telemetry ----------------------------------------------------------------

    def record(self, sample: Mapping[str, Any]) -> None:
        """Queue one telemetry sample (``at_ms``, ``battery_soc``, ...)."""
        self.spool.append(sample)

    def flush_telemetry(self, max_batches: int = 100) -> int:
        """Send spooled samples oldest first, in batches; return how many were sent."""
        sent = 0
        for _ in range(max_batches):
            batch = self.spool.peek(self.batch_size)
            if not batch:
                break
            r = self._client.post("/api/v1/device/telemetry", json={"samples": batch})
            self._check_answer(r, "sending telemetry")
            self.spool.remove_oldest(len(batch))
            sent += len(batch)
        return sent

    # --- the loop -----------------------------------------------------------------

    def step(self) -> SyncStatus:
        """Sync until nothing is pending (usually one call); never raises on an outage.

        A second call follows at once only to report newly applied settings or
        to go on backfilling a spool longer than one batch (at most 100 calls).
        """
        import httpx

        st = self.status
        st.settings_changed = False
        st.sent = 0
        try:
            for _ in range(100):
                st.settings_changed |= self.sync()
                if not self._report_pending and len(self.spool) == 0:
                    break
            st.online = True
            st.error = None
        except SettingsError as exc:
            st.error = f"refusing the server's settings, keeping the last good: {exc}"
            st.online = True
        except (httpx.TransportError, SyncError) as exc:
            if isinstance(exc, CredentialsError):
                st.error = str(exc)
            else:
                st.error = f"server unreachable, keeping last settings: {exc}"
            st.online = False
        st.spooled = len(self.spool)
        return st

    def run(
        self,
        stop: threading.Event,
        *,
        interval_s: float = 10.0,
        sample: Callable[[], Mapping[str, Any]] | None = None,
    ) -> None:
        """Sync every ``interval_s`` (or the server's suggestion) until ``stop`` is set.

        ``sample``, if given, is called once per cycle for a telemetry sample.
        """
        while not stop.is_set():
            if sample is not None:
                self.record(sample())
            self.step()
            wait = min(interval_s, self.poll_interval_s or interval_s)
            stop.wait(wait)

    def close(self) -> None:
        """Close the HTTP connection pool."""
        self._client.close()


def make_server_source(
    credentials: Credentials,
    state_dir: str | os.PathLike[str],
    *,
    telemetry_interval_s: float = 10.0,
    max_spool: int = 10_000,
) -> Any:
    """The agent's settings source backed by the server (``rfbump rsu run --server``).

    Returns a :class:`rfbump.agents.rsu_agent.SettingsSource` (imported here, when the
    agent is in use). The agent calls ``poll`` every ``settings_poll_s``; it
    makes one :meth:`ServerSync.sync` call per poll interval the server
    suggests (``poll_interval_s`` in its answers, 10 s by default; until the
    first answer, ``telemetry_interval_s``), or at the next ``poll`` when a
    report is waiting, and returns new :class:`RsuSettings` (or None).
    ``report`` (called by the agent after each status write with what it
    applies) queues the applied settings for the next sync when they change,
    and every ``telemetry_interval_s`` spools one telemetry sample built from
    the status; the spool goes with the next sync. So an agent makes one
    request per poll interval, plus one after a settings change. An
    unreachable server raises :class:`SyncError`, which the agent logs and
    rides out (it retries at the next interval).
    """
    import httpx

    from rfbump.agents.rsu_agent import SettingsSource

    class ServerSettingsSource(SettingsSource):
        name = "server"

        def __init__(self) -> None:
            self.sync = ServerSync(
                credentials,
                pathlib.Path(state_dir) / "server-sync",
                max_spool=max_spool,
                auto_report=False,
            )
            self._reported: tuple[int, str] | None = None
            self._next_sample_s = 0.0
            self._next_sync_s = 0.0  # monotonic; the first poll syncs at once

        def poll(self) -> RsuSettings | None:
            now = time.monotonic()
            if now < self._next_sync_s and not self.sync.report_pending:
                return None
            self._next_sync_s = now + (self.sync.poll_interval_s or telemetry_interval_s)
            try:
                changed = self.sync.sync()
            except httpx.TransportError as exc:
                raise SyncError(f"server unreachable, keeping last settings: {exc}") from None
            return self.sync.rsu_settings if changed else None

        def report(self, applied: RsuSettings, status: dict[str, Any]) -> None:
            now = time.time()
            key = (applied.version, applied.to_json())
            if key != self._reported:
                self.sync.report_later(applied.to_dict())  # goes with the next poll
                self._reported = key
            if now >= self._next_sample_s:
                self._next_sample_s = now + telemetry_interval_s
                self.sync.record(telemetry_from_status(status, now))

        def close(self) -> None:
            self.sync.close()

    return ServerSettingsSource()


def telemetry_from_status(status: Mapping[str, Any], now_s: float) -> dict[str, Any]:
    """One telemetry sample from the agent's status (``status.json``'s fields)."""
    power = status.get("power", {})
    radio = status.get("radio", {})
    return {
        "at_ms": int(now_s * 1000),
        "battery_soc": min(max(float(power.get("soc", 0.0)), 0.0), 1.0),
        "solar_power_w": max(float(power.get("solar_w", 0.0)), 0.0),
        "consumption_w": max(float(power.get("load_w", 0.0)), 0.0),
        "beacons_sent": int(status.get("beacons_sent", 0)),
        "uptime_s": max(float(status.get("uptime_s", 0.0)), 0.0),
        "errors": int(radio.get("errors", 0) or 0),
    }


def _detail(response: Any) -> str:
    try:
        body = response.json()
    except ValueError:
        return str(response.text)[:200]
    if isinstance(body, dict) and "detail" in body:
        return str(body["detail"])[:300]
    return str(body)[:200]


def register_device(
    server: str,
    username: str,
    password: str,
    rsu: Mapping[str, Any],
    out: str | os.PathLike[str],
    *,
    timeout_s: float = 10.0,
) -> Credentials:
    """Create an RSU on the server as an admin and save its one-time credential.

    Parameters
    ----------
    server
        Base URL of the management server, e.g. ``http://127.0.0.1:8000``.
    username, password
        An admin account.
    rsu
        The RSU's fields: ``id``, ``name``, and optionally ``road``,
        ``carriageway``, ``latitude_deg``, ``longitude_deg``, ``timezone``,
        ``certificate`` (PEM text), ``min_zone_speed_kmh``, ``max_zone_length_m``.
    out
        Credentials file to write (mode 0600). It is the only copy of the secret.
    """
    import httpx

    base = server.rstrip("/")
    try:
        with httpx.Client(base_url=base, timeout=timeout_s) as client:
            r = client.post("/api/v1/auth/login", json={"username": username, "password": password})
            if r.status_code != 200:
                raise CredentialsError(f"login as {username!r} failed: {_detail(r)}")
            token = r.json()["access_token"]
            r = client.post(
                "/api/v1/rsus", json=dict(rsu), headers={"Authorization": f"Bearer {token}"}
            )
            if r.status_code != 201:
                raise SyncError(f"registering RSU {rsu.get('id')}: {r.status_code} {_detail(r)}")
            body = r.json()
    except httpx.TransportError as exc:
        raise SyncError(f"cannot reach the server at {base}: {exc}") from None
    creds = Credentials(base, int(body["id"]), str(body["credential"]))
    creds.save(out)
    return creds


def wait_until(predicate: Callable[[], bool], timeout_s: float, step_s: float = 0.05) -> bool:
    """Poll ``predicate`` until true or ``timeout_s`` passes; return its last value."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(step_s)
    return predicate()
