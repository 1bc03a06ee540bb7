"""Hypothesis strategies of hostile input for the server, and what must never be stored.

The classes of issue 23, as values: digits that are not ASCII (``str.isdigit``
takes them, ``int`` does not), NaN and infinities (Python's JSON reader takes
them), numbers too large for a float or an int64, strings that are a valid
value plus a trailing newline (``$`` matches before it), names of folders and
files that are not time zones, control characters and lone surrogates, huge
strings, wide objects, deep nesting; and as raw bodies, nesting deeper than
any parser recurses and bodies past the size limit.
"""

from __future__ import annotations

import json
import math
from typing import Any

from hypothesis import strategies as st

NON_ASCII_DIGITS = "²³¹٠١٢٣٤٥٦٧٨٩۰۱۲۳०१२३௧൧๑໑༡၁០᠑０１９𝟎𝟙𝟡"
#: Values an honest client sends, to which the hostile variants are attached.
PLAUSIBLE = ["07:00", "24:00", "Africa/Lagos", "admin", "6", "6.0", "true", "v1", '"v1"', "1",
             "mon", "both", "operator", "rsu-1.abc"]  # fmt: skip
NOT_ZONES = ["America", "localtime", "posixrules", "Factory", "right/UTC", "posix/UTC",
             "Mars/Olympus", "../../etc/passwd", "/etc/localtime", "Etc", ""]  # fmt: skip


def _suffixed() -> st.SearchStrategy[str]:
    affix = st.sampled_from(["\n", "\r\n", " ", "\t", "\x00", "\u2028", "\ufeff", "\u00a0"])
    return st.tuples(st.sampled_from(PLAUSIBLE), affix, st.booleans()).map(
        lambda t: t[0] + t[1] if t[2] else t[1] + t[0]
    )


def _non_ascii_numbers() -> st.SearchStrategy[str]:
    digits = st.text(alphabet=NON_ASCII_DIGITS + "0123456789", min_size=1, max_size=12)
    return digits.filter(lambda s: not s.isascii()).flatmap(
        lambda d: st.sampled_from([d, f"v{d}", f'"v{d}"', f"rsu-{d}.x", f"{d}:00", f"0{d}.5"])
    )


def hostile_strings() -> st.SearchStrategy[str]:
    """Strings of every hostile class (each JSON-encodable with ``ensure_ascii``)."""
    return st.one_of(
        _non_ascii_numbers(),
        _suffixed(),
        st.sampled_from(NOT_ZONES),
        st.sampled_from(["NaN", "Infinity", "-inf", "1e400", "9" * 400, "0x10", "1_000", "+6"]),
        st.sampled_from(["\ud800", "a\udfffb", "\x00", "a\x00b", "\x1b[31m", "\u202e"]),
        st.integers(1, 200_000).map(lambda n: "x" * n),
        st.text(max_size=40),
    )


def hostile_numbers() -> st.SearchStrategy[Any]:
    """Numbers no field takes as they are: non-finite, past float and int64, or not numbers."""
    return st.one_of(
        st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, -0.0]),
        st.integers(min_value=2**63, max_value=10**400),
        st.integers(min_value=-(10**400), max_value=-(2**63)),
        st.sampled_from([True, False, "6", "6.0", "1e400", None, [6], {"value": 6}]),
    )


def _nested(depth: int, leaf: Any) -> Any:
    value: Any = leaf
    for i in range(depth):
        value = [value] if i % 2 else {"a": value}
    return value


def hostile_values() -> st.SearchStrategy[Any]:
    """Any hostile JSON value: strings, numbers, and wide or deep (but encodable) structures."""
    return st.one_of(
        hostile_strings(),
        hostile_numbers(),
        st.integers(1, 400).map(lambda d: _nested(d, 1)),  # json.dumps recurses: < ~900
        st.integers(1, 20_000).map(lambda n: {f"k{i}": i for i in range(n)}),
        st.integers(1, 20_000).map(lambda n: [0] * n),
    )


def _replace_somewhere(value: Any, path: list[Any], new: Any) -> Any:
    if not path:
        return new
    head, rest = path[0], path[1:]
    if isinstance(value, dict):
        return {**value, head: _replace_somewhere(value[head], rest, new)}
    out = list(value)
    out[head] = _replace_somewhere(out[head], rest, new)
    return out


def _paths(value: Any, prefix: list[Any] | None = None) -> list[list[Any]]:
    prefix = prefix or []
    out = [prefix]
    if isinstance(value, dict):
        for k, v in value.items():
            out += _paths(v, [*prefix, k])
    elif isinstance(value, list):
        for i, v in enumerate(value[:8]):
            out += _paths(v, [*prefix, i])
    return out


@st.composite
def mutated(draw: st.DrawFn, value: Any) -> Any:
    """``value`` (a generated body) with one node replaced by a hostile value, or a key added."""
    if isinstance(value, dict) and draw(st.integers(0, 4)) == 0:
        return {**value, draw(hostile_strings().filter(lambda k: len(k) < 1000)): 1}
    path = draw(st.sampled_from(_paths(value)))
    return _replace_somewhere(value, path, draw(hostile_values()))


def raw_bodies() -> st.SearchStrategy[bytes]:
    """Bodies no JSON encoder makes: nesting past any recursion limit, past the size limit,
    invalid UTF-8, 5,000-digit integers, NaN in every spelling."""
    return st.one_of(
        st.integers(1_000, 200_000).map(lambda n: b"[" * n + b"]" * n),
        st.integers(1_000, 100_000).map(lambda n: b'{"a":' * n + b"1" + b"}" * n),
        st.integers(1_000, 60_000).map(
            lambda n: json.dumps({f"k{i}": "v" for i in range(n)}).encode()
        ),
        st.just(b'{"x": ' + b"9" * 5000 + b"}"),
        st.just(b'{"x": "' + b"y" * 2_000_000 + b'"}'),  # past the 1 MiB limit
        st.sampled_from([b'{"a": NaN}', b'{"a": -Infinity}', b"NaN", b"\xff\xfe{}", b"{", b""]),
    )


def form_values() -> st.SearchStrategy[str]:
    """What a form field can carry: any hostile string (forms are text)."""
    return hostile_strings().filter(lambda s: "\ud800" not in s and "\udfff" not in s)


# --- nothing invalid stored --------------------------------------------------------------


def assert_nothing_invalid_stored(engine: Any) -> dict[str, int]:
    """Every row a hostile run could have written is valid; return how many were checked."""
    from pydantic import TypeAdapter
    from sqlalchemy import select
    from sqlalchemy.orm import Session

    from rfbump.rsu.settings import timezone_problem
    from rfbump.server.models import ROLES, Rsu, Shadow, Telemetry, User
    from rfbump.server.schemas import MultilineText, SettingsIn, Text, UserCreate
    from rfbump.server.validation import check_report, check_settings

    text, lines = TypeAdapter(Text), TypeAdapter(MultilineText)
    counts = {"rsus": 0, "shadows": 0, "users": 0, "telemetry": 0}
    with Session(engine) as db:
        for rsu in db.scalars(select(Rsu)):
            for field in (rsu.name, rsu.road, rsu.carriageway):
                text.validate_python(field)
            if rsu.certificate is not None:
                lines.validate_python(rsu.certificate)
            assert timezone_problem(rsu.timezone) is None, rsu.timezone
            counts["rsus"] += 1
        for sh, rsu in db.execute(select(Shadow, Rsu).join(Rsu, Rsu.id == Shadow.rsu_id)):
            check_settings(SettingsIn.model_validate(sh.desired), rsu.permissions or {})
            if sh.reported is not None:
                check_report({**sh.reported, "version": sh.reported_version})
            counts["shadows"] += 1
        for user in db.scalars(select(User)):
            UserCreate(username=user.username, password="x" * 8, role=user.role)  # type: ignore[arg-type]
            assert user.role in ROLES
            counts["users"] += 1
        for t in db.scalars(select(Telemetry)):
            values = (t.battery_soc, t.solar_power_w, t.consumption_w, t.uptime_s)
            assert all(math.isfinite(v) for v in values), values
            assert 0 <= t.battery_soc <= 1
            counts["telemetry"] += 1
    return counts
