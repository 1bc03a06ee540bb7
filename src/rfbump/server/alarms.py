"""Alarm history: when each alarm was raised and when it cleared.

The active alarms are computed from the stored state
(:func:`rfbump.server.services.alarms_for`), the same on every instance. What
an authority also needs is their history: that RSU 12 went offline at 02:10
and came back at 05:40. :func:`record_transitions` compares the alarms active
now with the ones recorded as open (table ``alarms_open``) and writes a
``raised`` or ``cleared`` event (table ``alarm_events``) for each difference,
in one transaction. Each worker runs it every ``alarm_check_s``
(:func:`run_periodically`); on PostgreSQL one instance at a time does it (a
transaction-scoped advisory lock that the others skip), and the primary key of
``alarms_open`` makes a second writer's duplicate fail rather than record an
alarm twice.
"""

from __future__ import annotations

import asyncio
import contextlib
import sys
from typing import cast

from sqlalchemy import delete, select, text
from sqlalchemy.exc import IntegrityError, OperationalError
from sqlalchemy.orm import Session, sessionmaker

from rfbump.server import services
from rfbump.server.config import ServerSettings
from rfbump.server.db import now_ms
from rfbump.server.models import AlarmEvent, AlarmOpen, Rsu, Shadow
from rfbump.server.schemas import Alarm

_LOCK_KEY = 727008


def record_transitions(
    db: Session, cfg: ServerSettings, at_ms: int | None = None
) -> tuple[int, int]:
    """Write the raise and clear events since the last check; return their counts.

    Returns ``(0, 0)`` without looking when another instance holds the check.
    """
    t = now_ms() if at_ms is None else at_ms
    if db.get_bind().dialect.name == "postgresql":
        got = db.execute(text(f"SELECT pg_try_advisory_xact_lock({_LOCK_KEY})")).scalar()
        if not got:
            db.rollback()
            return 0, 0
    # Only the columns the alarms need, as rows (no ORM objects: 10,000 RSUs a minute).
    rows = db.execute(
        select(
            Rsu.id, Rsu.created_ms, Rsu.last_seen_ms, Rsu.last_battery_soc,
            Rsu.last_telemetry_ms, Shadow.desired_version, Shadow.desired_ms,
            Shadow.reported_version,
        ).join(Shadow, Shadow.rsu_id == Rsu.id)
    )  # fmt: skip
    active: dict[tuple[int, str], Alarm] = {
        (a.rsu_id, a.kind): a
        for row in rows
        for a in services.alarms_for(cast(Rsu, row), cast(Shadow, row), cfg, t)
    }
    recorded = {(o.rsu_id, o.kind): o for o in db.scalars(select(AlarmOpen))}
    raised = cleared = 0
    for key in sorted(active.keys() - recorded.keys()):
        a = active[key]
        db.add(AlarmOpen(rsu_id=a.rsu_id, kind=a.kind, raised_ms=t, message=a.message[:200]))
        db.add(AlarmEvent(rsu_id=a.rsu_id, kind=a.kind, event="raised", at_ms=t,
                          since_ms=a.since_ms, message=a.message[:200]))  # fmt: skip
        raised += 1
    for key in sorted(recorded.keys() - active.keys()):
        o = recorded[key]
        db.execute(
            delete(AlarmOpen)
            .where(AlarmOpen.rsu_id == o.rsu_id, AlarmOpen.kind == o.kind)
            .execution_options(synchronize_session=False)
        )
        message = f"cleared (raised: {o.message})"[:200]
        db.add(AlarmEvent(rsu_id=o.rsu_id, kind=o.kind, event="cleared", at_ms=t,
                          since_ms=o.raised_ms, message=message))  # fmt: skip
        cleared += 1
    try:
        db.commit()
    except IntegrityError:  # another worker recorded the same transition first
        db.rollback()
        return 0, 0
    return raised, cleared


async def run_periodically(factory: sessionmaker[Session], cfg: ServerSettings) -> None:
    """Check every ``cfg.alarm_check_s`` until cancelled; a database outage is skipped."""
    from fastapi.concurrency import run_in_threadpool

    def once() -> None:
        with factory() as db:
            record_transitions(db, cfg)

    while True:
        await asyncio.sleep(cfg.alarm_check_s)
        try:
            await run_in_threadpool(once)
        except OperationalError as exc:
            print(f"rfbump serve: alarm check skipped: {exc.orig}", file=sys.stderr, flush=True)
        except Exception as exc:  # keep the server serving; say what went wrong
            with contextlib.suppress(Exception):
                print(f"rfbump serve: alarm check failed: {exc!r}", file=sys.stderr, flush=True)
