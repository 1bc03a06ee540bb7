"""Helpers shared by H2's subcommands: validation at the edge, JSON and table output."""

from __future__ import annotations

import json
import math
import re
from typing import Any

from rfbump.errors import ParameterError


def check_range(
    option: str,
    value: float,
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = True,
    high_open: bool = False,
    unit: str = "",
) -> float:
    """Raise :class:`ParameterError` naming ``option`` unless ``value`` is in range.

    The allowed range is printed the way a user reads it, e.g. ``(0, 300] km/h``.
    """
    lo_s = "-inf" if low is None else f"{low:g}"
    hi_s = "inf" if high is None else f"{high:g}"
    allowed = (
        f"{'(' if low_open or low is None else '['}{lo_s}, {hi_s}"
        f"{')' if high_open or high is None else ']'}"
    )
    if unit:
        allowed += f" {unit}"
    bad = not math.isfinite(value)
    if low is not None:
        bad = bad or (value <= low if low_open else value < low)
    if high is not None:
        bad = bad or (value >= high if high_open else value > high)
    if bad:
        raise ParameterError(option, value, allowed)
    return value


#: A decimal number as a user types it, in ASCII digits only (``float()`` would also
#: take "٦", "nan", "inf", " 6" and "6_0").
_NUMBER = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?", re.ASCII)


def strict_number(option: str, text: str | None) -> float | None:
    """Parse an option's number strictly (``None`` stays ``None``).

    Raises
    ------
    ParameterError
        Naming ``option``: not a decimal number in ASCII digits (NaN, infinities,
        other scripts' digits, spaces, a trailing newline), or too large to be finite.
    """
    if text is None:
        return None
    allowed = "a finite decimal number in ASCII digits, such as 6.4540312"
    if not _NUMBER.fullmatch(text):
        raise ParameterError(option, text, allowed)
    value = float(text)
    if not math.isfinite(value):
        raise ParameterError(option, text, allowed)
    return value


def print_json(data: Any) -> None:
    """Print ``data`` as indented JSON on stdout."""
    print(json.dumps(data, indent=2))
