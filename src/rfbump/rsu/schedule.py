"""Time-of-day schedules: is the RSU active now, and until when?

A schedule is a list of weekly windows (:class:`~rfbump.rsu.settings.ScheduleWindow`)
in the site's local time (IANA zone, ``Africa/Lagos`` by default, through
:mod:`zoneinfo`, so a site in a zone with daylight saving is handled too).
An empty schedule means "always active".

Outside its windows the RSU keeps beaconing, with ``enabled = False``
------------------------------------------------------------------------
We chose an explicit, signed *disabled* beacon (at a reduced rate, see
:class:`rfbump.agents.rsu_agent.RsuConfig`) over falling silent, because:

* silence is ambiguous: an IVU (and the road authority's monitoring) cannot
  tell a switched-off zone from a dead, jammed or stolen RSU; a signed
  ``disabled`` beacon says "I am here, working, and no zone is in force";
* a vehicle that is mid-approach when a window closes gets an authoritative
  answer instead of running on its distance estimate alone;
* the sequence numbers, the certificate frame and the radio path are kept in
  use, so a fault shows up at once rather than at the next window's start;
* the cost is small: at 1 Hz the transmitter's duty cycle is a tenth of the
  active one (see :mod:`rfbump.rsu.power`), and in low-battery mode the
  disabled beacon is the first thing that is slowed down further.
"""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

from rfbump.rsu.settings import RsuSettings

_WEEK_MIN = 7 * 24 * 60


def _week_minute(local: datetime) -> float:
    """Minutes since the local Monday 00:00 (fractional)."""
    return (
        local.weekday() * 1440
        + local.hour * 60
        + local.minute
        + (local.second + local.microsecond / 1e6) / 60.0
    )


def in_window(settings: RsuSettings, when: datetime) -> bool:
    """Whether ``when`` (timezone-aware) lies inside one of the schedule's windows.

    An empty schedule is always "inside". Window ends are exclusive.
    """
    if when.tzinfo is None:
        raise ValueError("when must be timezone-aware")
    if not settings.schedule:
        return True
    m = _week_minute(when.astimezone(settings.tz))
    return any(a <= m < b for w in settings.schedule for a, b in w.intervals_min())


def is_active(settings: RsuSettings, when: datetime) -> bool:
    """Whether the zone is in force at ``when``: enabled and inside a window."""
    return settings.enabled and in_window(settings, when)


def next_change(settings: RsuSettings, when: datetime) -> datetime | None:
    """The next instant after ``when`` at which :func:`in_window` changes.

    Returns ``None`` when it never changes (no schedule). The search walks the
    window edges of this and the next week in local time, then converts back to
    UTC (so it is right across a daylight-saving change, to the minute).
    """
    if when.tzinfo is None:
        raise ValueError("when must be timezone-aware")
    if not settings.schedule:
        return None
    tz = settings.tz
    local = when.astimezone(tz)
    monday = (local - timedelta(days=local.weekday())).replace(
        hour=0, minute=0, second=0, microsecond=0, tzinfo=None
    )
    now_state = in_window(settings, when)
    edges: list[datetime] = []
    for week in (0, 1, 2):
        for w in settings.schedule:
            for a, b in w.intervals_min():
                for m in (a, b):
                    naive = monday + timedelta(minutes=m + week * _WEEK_MIN)
                    edges.append(naive.replace(tzinfo=tz).astimezone(UTC))
    for edge in sorted(set(edges)):
        if edge > when and in_window(settings, edge) != now_state:
            return edge
    return None
