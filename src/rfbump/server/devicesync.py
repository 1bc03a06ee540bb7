"""The devices' hot path: many RSUs' syncs in one transaction (group commit).

Ten thousand RSUs that each sync every 10 s make a thousand small requests per
second. One transaction per request would cost a thousand commits (each an
fsync) and a thousand round trips of SQL per second; here every worker process
has one :class:`DeviceSyncBatcher`, a thread that takes whatever device
requests are waiting, handles them all in **one transaction** with a few
multi-row statements, commits, and only then answers each request:

1. one ``SELECT`` of the RSUs' credential digests, last-seen times and desired
   versions (``id IN (...)``);
2. the presented credential of each request checked against its stored digest
   (``hmac.compare_digest``: constant time);
3. one multi-row ``INSERT ... ON CONFLICT DO NOTHING RETURNING`` of every
   request's telemetry samples (a resent sample is skipped, and counted as a
   duplicate);
4. one batched ``UPDATE`` of the RSUs' last-seen time and latest battery state
   (a bare poll writes last-seen at most every :data:`TOUCH_AFTER_MS`);
5. the reported settings of the requests that carry one (rare: after a change),
   with their audit entries;
6. the desired settings documents of the RSUs whose version differs from the
   one the device holds (rare);
7. ``COMMIT``, then every request of the batch is answered.

A request is therefore acknowledged only once its data is durable, and all of a
request's data is in one transaction: after a SIGKILL every acknowledged write
is there and none is half there. While one batch commits, the next one fills,
so the batch size follows the load by itself (no timer, no added delay). If a
batch fails for a reason that is not the database going away, its requests are
retried one by one, so one bad request cannot fail its neighbours. A database
that is down fails the whole batch; the API answers those requests 503.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import threading
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy import Engine, Table, bindparam, case, insert, or_, select, update
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.exc import DBAPIError, OperationalError

from rfbump.server.db import now_ms
from rfbump.server.models import AuditEntry, Rsu, Shadow, Telemetry

#: A poll that writes nothing else marks its RSU seen at most this often [ms].
TOUCH_AFTER_MS = 120_000
#: At most this many requests in one transaction.
MAX_BATCH = 512

_rsus: Table = Rsu.__table__  # type: ignore[assignment]
_shadows: Table = Shadow.__table__  # type: ignore[assignment]
_telemetry: Table = Telemetry.__table__  # type: ignore[assignment]
_audit: Table = AuditEntry.__table__  # type: ignore[assignment]


@dataclass
class SyncRequest:
    """One device request, parsed and validated by the API.

    ``have_versions``: the desired versions the device already holds (its
    ``If-None-Match`` or ``desired_version``); the desired document is fetched
    only when the current version is not among them (and ``want_desired``).
    ``samples`` are telemetry
    rows (the ``TelemetrySample`` fields), ``reported`` a settings document with
    its ``version``.
    """

    rsu_id: int
    digest: str
    have_versions: frozenset[int] = frozenset()
    samples: list[dict[str, Any]] = field(default_factory=list)
    reported: dict[str, Any] | None = None
    want_desired: bool = True


@dataclass
class SyncResult:
    """What the batch did for one request (``authorized`` False: answer 401)."""

    authorized: bool
    desired_version: int = 0
    desired: dict[str, Any] | None = None
    accepted: int = 0
    duplicates: int = 0


_UNAUTHORIZED = SyncResult(authorized=False)


class DeviceSyncBatcher:
    """Group commit of device requests for one worker process (see the module doc).

    :meth:`submit` is awaited by the API's async handlers; the batch thread
    resolves the futures on their event loop after the commit.
    """

    def __init__(self, engine: Engine, *, max_batch: int = MAX_BATCH) -> None:
        self.engine = engine
        self.max_batch = max_batch
        self._pending: deque[tuple[SyncRequest, asyncio.Future[SyncResult]]] = deque()
        self._cv = threading.Condition()
        self._thread: threading.Thread | None = None
        self._stopping = False
        #: Batches committed and requests answered (for the benchmark and tests).
        self.batches = 0
        self.requests = 0
        dialect = engine.dialect.name
        self._insert = postgresql.insert if dialect == "postgresql" else sqlite.insert
        self._pg = _PgPath(engine) if engine.dialect.driver == "psycopg" else None

    # --- the API side ------------------------------------------------------------------

    def start(self) -> None:
        """Start the batch thread (idempotent)."""
        with self._cv:
            if self._thread is not None and self._thread.is_alive():
                return
            self._stopping = False
            self._thread = threading.Thread(
                target=self._run, name="rfbump-device-sync", daemon=True
            )
            self._thread.start()

    def stop(self, timeout_s: float = 10.0) -> None:
        """Finish the waiting requests, then stop the thread."""
        with self._cv:
            self._stopping = True
            self._cv.notify()
            thread = self._thread
        if thread is not None:
            thread.join(timeout_s)
        self._thread = None
        if self._pg is not None:
            self._pg.close()

    async def submit(self, request: SyncRequest) -> SyncResult:
        """Queue one request; return its result once its batch is committed."""
        fut: asyncio.Future[SyncResult] = asyncio.get_running_loop().create_future()
        if self._thread is None or not self._thread.is_alive():
            self.start()
        with self._cv:
            self._pending.append((request, fut))
            self._cv.notify()
        return await fut

    # --- the batch thread --------------------------------------------------------------

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._pending and not self._stopping:
                    self._cv.wait()
                if not self._pending and self._stopping:
                    return
                n = min(len(self._pending), self.max_batch)
                batch = [self._pending.popleft() for _ in range(n)]
            self._handle(batch)

    def _handle(self, batch: list[tuple[SyncRequest, asyncio.Future[SyncResult]]]) -> None:
        requests = [r for r, _ in batch]
        outcome: list[SyncResult] | BaseException
        try:
            outcome = self.process(requests)
        except Exception as exc:  # delivered to the waiting handlers, which map it to 503
            outcome = exc
        if isinstance(outcome, DBAPIError) and len(batch) > 1 and not _is_unavailable(outcome):
            # Not the database going away: isolate the request that fails.
            for one in batch:
                self._handle([one])
            return
        self.batches += 1
        self.requests += len(batch)
        by_loop: dict[asyncio.AbstractEventLoop, list[Any]] = {}
        for i, (_, fut) in enumerate(batch):
            value = outcome if isinstance(outcome, BaseException) else outcome[i]
            by_loop.setdefault(fut.get_loop(), []).append((fut, value))
        for loop, items in by_loop.items():
            # A closed event loop: nobody is waiting any more.
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(_resolve, items)

    def process(self, requests: list[SyncRequest]) -> list[SyncResult]:
        """Handle ``requests`` in one transaction; return their results in order."""
        if self._pg is not None:
            return self._pg.process(requests)
        return self._process_core(requests)

    def _process_core(self, requests: list[SyncRequest]) -> list[SyncResult]:
        """The portable path (SQLAlchemy Core; SQLite)."""
        t = now_ms()
        ids = sorted({r.rsu_id for r in requests})
        with self.engine.begin() as conn:
            rows = conn.execute(
                select(
                    _rsus.c.id,
                    _rsus.c.credential_hash,
                    _rsus.c.last_seen_ms,
                    _shadows.c.desired_version,
                )
                .join(_shadows, _shadows.c.rsu_id == _rsus.c.id)
                .where(_rsus.c.id.in_(ids))
            ).all()
            known = {row[0]: row for row in rows}
            results, ok = _authorize(requests, known)
            if not ok:
                return results
            self._store_telemetry(conn, requests, results, ok, t)
            self._touch(conn, requests, ok, known, t)
            for i in ok:
                if requests[i].reported is not None:
                    self._store_report(conn, requests[i], t)
            stale = [
                i
                for i in ok
                if requests[i].want_desired
                and results[i].desired_version not in requests[i].have_versions
            ]
            if stale:
                docs = {
                    row[0]: (int(row[1]), row[2])
                    for row in conn.execute(
                        select(
                            _shadows.c.rsu_id, _shadows.c.desired_version, _shadows.c.desired
                        ).where(_shadows.c.rsu_id.in_(sorted({requests[i].rsu_id for i in stale})))
                    )
                }
                for i in stale:
                    version, doc = docs[requests[i].rsu_id]
                    results[i].desired_version = version
                    if version not in requests[i].have_versions:
                        results[i].desired = doc
        return results

    def _store_telemetry(
        self,
        conn: Any,
        requests: list[SyncRequest],
        results: list[SyncResult],
        ok: list[int],
        t: int,
    ) -> None:
        rows: list[dict[str, Any]] = []
        owner: dict[tuple[int, int], int] = {}
        for i in ok:
            r = requests[i]
            for s in r.samples:
                key = (r.rsu_id, int(s["at_ms"]))
                if key in owner:
                    continue  # the same sample twice in one batch: stored once
                owner[key] = i
                rows.append({"rsu_id": r.rsu_id, "received_ms": t, **s})
        if not rows:
            return
        stmt = (
            self._insert(_telemetry)
            .on_conflict_do_nothing()
            .returning(_telemetry.c.rsu_id, _telemetry.c.at_ms)
        )
        stored = conn.execute(stmt, rows).all()
        for rsu_id, at_ms in stored:
            results[owner[(int(rsu_id), int(at_ms))]].accepted += 1
        for i in ok:
            results[i].duplicates = len(requests[i].samples) - results[i].accepted

    def _touch(
        self,
        conn: Any,
        requests: list[SyncRequest],
        ok: list[int],
        known: dict[int, Any],
        t: int,
    ) -> None:
        """Last-seen time and latest battery state of each RSU heard from."""
        newest: dict[int, dict[str, Any]] = {}
        seen: set[int] = set()
        for i in ok:
            r = requests[i]
            if _needs_touch(r, known[r.rsu_id][2], t):
                seen.add(r.rsu_id)
            for s in r.samples:
                cur = newest.get(r.rsu_id)
                if cur is None or s["at_ms"] > cur["at_ms"]:
                    newest[r.rsu_id] = s
        with_samples = [
            {"b_id": rid, "b_t": t, "b_at": s["at_ms"], "b_soc": s["battery_soc"]}
            for rid, s in sorted(newest.items())
        ]
        if with_samples:
            fresher = or_(
                _rsus.c.last_telemetry_ms.is_(None),
                _rsus.c.last_telemetry_ms <= bindparam("b_at"),
            )
            conn.execute(
                update(_rsus)
                .where(_rsus.c.id == bindparam("b_id"))
                .values(
                    last_seen_ms=bindparam("b_t"),
                    last_battery_soc=case(
                        (fresher, bindparam("b_soc")), else_=_rsus.c.last_battery_soc
                    ),
                    last_telemetry_ms=case(
                        (fresher, bindparam("b_at")), else_=_rsus.c.last_telemetry_ms
                    ),
                ),
                with_samples,
            )
        only_seen = [{"b_id": rid, "b_t": t} for rid in sorted(seen - newest.keys())]
        if only_seen:
            conn.execute(
                update(_rsus)
                .where(_rsus.c.id == bindparam("b_id"))
                .values(last_seen_ms=bindparam("b_t")),
                only_seen,
            )

    def _store_report(self, conn: Any, r: SyncRequest, t: int) -> None:
        """What the RSU says it applies; audited when it changes."""
        assert r.reported is not None
        report = dict(r.reported)
        version = int(report.pop("version"))
        old = conn.execute(
            select(_shadows.c.reported_version, _shadows.c.reported).where(
                _shadows.c.rsu_id == r.rsu_id
            )
        ).first()
        conn.execute(
            update(_shadows)
            .where(_shadows.c.rsu_id == r.rsu_id)
            .values(reported=report, reported_version=version, reported_ms=t)
        )
        if old is None or old[0] != version or old[1] != report:
            conn.execute(
                insert(_audit).values(
                    at_ms=t,
                    actor=f"device:{r.rsu_id}",
                    action="settings.reported",
                    target=f"rsu:{r.rsu_id}",
                    before=None,
                    after={**report, "version": version},
                )
            )


class _PgPath:
    """The PostgreSQL path: psycopg on one connection of its own, four statements a batch.

    Each statement has one shape whatever the batch size (arrays through
    ``unnest``), so psycopg prepares it once and PostgreSQL plans it once: per
    batch, a ``SELECT``, an ``INSERT``, an ``UPDATE`` and the ``COMMIT`` (plus
    the rare reports and settings documents). No pool checkout and no ping per
    batch: the connection is reopened only after it failed. Errors are raised
    as SQLAlchemy's, so the API maps them like every other database error.
    """

    SELECT = (
        "SELECT r.id, r.credential_hash, r.last_seen_ms, s.desired_version FROM rsus r "
        "JOIN shadows s ON s.rsu_id = r.id WHERE r.id = ANY(%s::bigint[])"
    )
    INSERT = (
        "INSERT INTO telemetry (rsu_id, at_ms, received_ms, battery_soc, solar_power_w, "
        "consumption_w, beacons_sent, uptime_s, errors) SELECT * FROM unnest("
        "%s::bigint[], %s::bigint[], %s::bigint[], %s::float8[], %s::float8[], %s::float8[], "
        "%s::bigint[], %s::float8[], %s::int[]) ON CONFLICT DO NOTHING RETURNING rsu_id, at_ms"
    )
    # Last seen for every RSU in the arrays; battery and telemetry time where the
    # newest sample is fresher than the stored one (at is null for a bare poll).
    UPDATE = (
        "UPDATE rsus AS r SET last_seen_ms = %s, "
        "last_battery_soc = CASE WHEN v.at IS NOT NULL AND (r.last_telemetry_ms IS NULL OR "
        "r.last_telemetry_ms <= v.at) THEN v.soc ELSE r.last_battery_soc END, "
        "last_telemetry_ms = CASE WHEN v.at IS NOT NULL AND (r.last_telemetry_ms IS NULL OR "
        "r.last_telemetry_ms <= v.at) THEN v.at ELSE r.last_telemetry_ms END "
        "FROM unnest(%s::bigint[], %s::bigint[], %s::float8[]) AS v(id, at, soc) "
        "WHERE r.id = v.id"
    )
    DESIRED = (
        "SELECT rsu_id, desired_version, desired FROM shadows WHERE rsu_id = ANY(%s::bigint[])"
    )
    REPORTED_OLD = "SELECT reported_version, reported FROM shadows WHERE rsu_id = %s"
    REPORT = (
        "UPDATE shadows SET reported = %s, reported_version = %s, reported_ms = %s "
        "WHERE rsu_id = %s"
    )
    AUDIT = (
        "INSERT INTO audit_log (at_ms, actor, action, target, before, after) "
        "VALUES (%s, %s, 'settings.reported', %s, NULL, %s)"
    )

    def __init__(self, engine: Engine) -> None:
        u = engine.url
        self._connect_args: dict[str, Any] = {
            "host": u.host or "localhost",
            "port": u.port or 5432,
            "user": u.username,
            "password": u.password,
            "dbname": u.database,
            "connect_timeout": 5,
            **{k: v for k, v in u.query.items() if isinstance(v, str)},
        }
        self._conn: Any = None

    def close(self) -> None:
        if self._conn is not None:
            with contextlib.suppress(Exception):
                self._conn.close()
            self._conn = None

    def process(self, requests: list[SyncRequest]) -> list[SyncResult]:
        import psycopg

        for attempt in range(3):
            try:
                if self._conn is None or self._conn.closed:
                    self._conn = psycopg.connect(**self._connect_args)
                try:
                    return self._process(self._conn, requests)
                except BaseException:
                    if not (self._conn.closed or self._conn.broken):
                        self._conn.rollback()
                    raise
            except (psycopg.errors.DeadlockDetected, psycopg.errors.SerializationFailure):
                if attempt == 2:  # a deadlock with another worker, three times over
                    raise
            except psycopg.Error as exc:
                conn = self._conn
                lost = conn is None or conn.closed or conn.broken
                if lost or isinstance(exc, psycopg.OperationalError | psycopg.InterfaceError):
                    self.close()  # the database went away: reconnect at the next batch
                    raise OperationalError("device sync", None, exc) from None
                raise DBAPIError("device sync", None, exc) from None
        raise AssertionError("unreachable")

    def _process(self, conn: Any, requests: list[SyncRequest]) -> list[SyncResult]:
        from psycopg.types.json import Json

        t = now_ms()
        ids = sorted({r.rsu_id for r in requests})
        cur = conn.cursor()
        known = {row[0]: row for row in cur.execute(self.SELECT, (ids,)).fetchall()}
        results, ok = _authorize(requests, known)
        if not ok:
            conn.rollback()
            return results
        # Telemetry: one INSERT for the whole batch.
        cols: list[list[Any]] = [[] for _ in range(9)]
        owner: dict[tuple[int, int], int] = {}
        newest: dict[int, tuple[int, float]] = {}
        seen: set[int] = set()
        for i in ok:
            r = requests[i]
            if _needs_touch(r, known[r.rsu_id][2], t):
                seen.add(r.rsu_id)
            for s in r.samples:
                at = int(s["at_ms"])
                key = (r.rsu_id, at)
                if key in owner:
                    continue
                owner[key] = i
                for col, v in zip(cols, (r.rsu_id, at, t, s["battery_soc"], s["solar_power_w"],
                                         s["consumption_w"], s["beacons_sent"], s["uptime_s"],
                                         s.get("errors", 0)), strict=True):  # fmt: skip
                    col.append(v)
                cur_newest = newest.get(r.rsu_id)
                if cur_newest is None or at > cur_newest[0]:
                    newest[r.rsu_id] = (at, s["battery_soc"])
        if owner:
            for rsu_id, at_ms in cur.execute(self.INSERT, cols).fetchall():
                results[owner[(int(rsu_id), int(at_ms))]].accepted += 1
        for i in ok:
            results[i].duplicates = len(requests[i].samples) - results[i].accepted
        # Last seen and battery: one UPDATE, in id order (the same lock order everywhere).
        touch = sorted(seen)
        if touch:
            ats = [newest[rid][0] if rid in newest else None for rid in touch]
            socs = [newest[rid][1] if rid in newest else None for rid in touch]
            cur.execute(self.UPDATE, (t, touch, ats, socs))
        for i in ok:
            rep = requests[i].reported
            if rep is None:
                continue
            report = dict(rep)
            version = int(report.pop("version"))
            rid = requests[i].rsu_id
            old = cur.execute(self.REPORTED_OLD, (rid,)).fetchone()
            cur.execute(self.REPORT, (Json(report), version, t, rid))
            if old is None or old[0] != version or old[1] != report:
                cur.execute(
                    self.AUDIT,
                    (t, f"device:{rid}", f"rsu:{rid}", Json({**report, "version": version})),
                )
        stale = [
            i
            for i in ok
            if requests[i].want_desired
            and results[i].desired_version not in requests[i].have_versions
        ]
        if stale:
            want = sorted({requests[i].rsu_id for i in stale})
            docs = {row[0]: (int(row[1]), row[2]) for row in cur.execute(self.DESIRED, (want,))}
            for i in stale:
                version, doc = docs[requests[i].rsu_id]
                results[i].desired_version = version
                if version not in requests[i].have_versions:
                    results[i].desired = doc
        conn.commit()
        return results


def _authorize(
    requests: list[SyncRequest], known: dict[int, Any]
) -> tuple[list[SyncResult], list[int]]:
    """Check each request's credential digest against its RSU's row.

    ``known`` maps an RSU id to its row ``(id, digest, _, desired_version, ...)``.
    Returns one result per request (unauthorized ones final) and the indexes of
    the authorized requests. The digest comparison is constant-time.
    """
    results: list[SyncResult] = []
    ok: list[int] = []
    for i, r in enumerate(requests):
        row = known.get(r.rsu_id)
        if row is None or not hmac.compare_digest(row[1], r.digest):
            results.append(_UNAUTHORIZED)
            continue
        results.append(SyncResult(authorized=True, desired_version=int(row[3])))
        ok.append(i)
    return results, ok


def _needs_touch(request: SyncRequest, last_seen_ms: int | None, t_ms: int) -> bool:
    """Whether a request must write its RSU's last-seen time.

    Anything carrying data does; a bare poll only when last-seen is unset or
    older than :data:`TOUCH_AFTER_MS` (so an idle fleet's polls stay read-only).
    """
    return bool(
        request.samples
        or request.reported is not None
        or last_seen_ms is None
        or (t_ms - last_seen_ms > TOUCH_AFTER_MS)
    )


def _resolve(items: list[tuple[asyncio.Future[SyncResult], Any]]) -> None:
    for fut, value in items:
        if fut.done():  # the client went away and its handler was cancelled
            continue
        if isinstance(value, BaseException):
            fut.set_exception(value)
        else:
            fut.set_result(value)


def _is_unavailable(exc: DBAPIError) -> bool:
    return isinstance(exc, OperationalError) or bool(exc.connection_invalidated)
