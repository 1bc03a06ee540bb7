"""Frames read from a file: hex lines, a radio log, or one raw binary frame.

``rfbump beacon decode --input FILE`` (or ``-`` for standard input) and
``rfbump beacon record`` use this. :func:`parse_recording` takes the file's
bytes and returns the frames in it, each with where it came from; it reads
nothing itself (the caller reads at most :data:`MAX_INPUT_BYTES`), so it is
pure and bounded, and the fuzz harness drives it with arbitrary bytes.

Formats, told apart by their first bytes:

- **raw**: the input starts with the frame magic ``RB``: the whole input is
  one frame, as received.
- **text**: UTF-8 lines; blank lines and lines starting with ``#`` are
  skipped. A line is either a frame in hex (``0x`` prefix and spaces allowed)
  or a radio-log record, a JSON object as ``rfbump beacon record`` writes::

      {"t_ms": 1800000000010, "rssi_dbm": -61.5, "hex": "5242..."}

  ``t_ms`` (the receiver's time, Unix ms) and ``rssi_dbm`` (``null`` when the
  radio does not know it) are optional; ``hex`` is required; any other key is
  refused.

A frame longer than any rfbump frame is passed on as it is (the codec refuses
it by its length, with a clear error), but a line longer than
:data:`MAX_LINE_CHARS` is refused here: no frame is that long in hex.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any, Final

from rfbump.errors import DataError

#: The most input a caller should read (64 MiB); more is refused before parsing.
MAX_INPUT_BYTES: Final = 64 * 1024 * 1024
#: The longest text line accepted (4 MiB: a 2 MiB frame in hex, or its radio-log record).
MAX_LINE_CHARS: Final = 4 * 1024 * 1024
#: Largest receiver time a record may carry (the frames' 48-bit millisecond clock).
_T_MS_MAX: Final = (1 << 48) - 1
_HEX: Final = frozenset("0123456789abcdefABCDEF")
_LOG_KEYS: Final = frozenset({"t_ms", "rssi_dbm", "hex"})


class RecordingError(DataError):
    """A frame file that cannot be read as frames (naming the line and what is wrong)."""

    def __init__(self, message: str, *, line: int | None = None) -> None:
        self.line = line
        super().__init__(message if line is None else f"line {line}: {message}")


@dataclass(frozen=True, slots=True)
class RecordedFrame:
    """One frame of a file.

    Attributes
    ----------
    data
        The frame's bytes.
    line
        The line it was on (1-based; 0 for a raw binary frame).
    t_ms
        The receiver's time of a radio-log record [ms, Unix epoch], else ``None``.
    rssi_dbm
        The RSSI a radio-log record carries [dBm], else ``None``.
    """

    data: bytes
    line: int
    t_ms: int | None = None
    rssi_dbm: float | None = None


def parse_hex(text: str, *, line: int | None = None) -> bytes:
    """A frame from its hex (white space and a ``0x`` prefix allowed)."""
    cleaned = "".join(text.split()).removeprefix("0x")
    if not cleaned or len(cleaned) % 2 or not _HEX.issuperset(cleaned):
        shown = cleaned[:24] + ("..." if len(cleaned) > 24 else "")
        raise RecordingError(
            f"{shown!r} is not a frame in hex (an even number of hex digits)", line=line
        )
    return bytes.fromhex(cleaned)


def parse_recording(data: bytes) -> list[RecordedFrame]:
    """The frames in a file's bytes (see the module docstring for the formats).

    Raises
    ------
    RecordingError
        The input is larger than :data:`MAX_INPUT_BYTES`, not UTF-8 text nor a
        raw frame, or a line is neither hex nor a radio-log record; the
        message names the line.
    """
    if len(data) > MAX_INPUT_BYTES:
        raise RecordingError(f"input of {len(data)} bytes is larger than {MAX_INPUT_BYTES}")
    if data.startswith(b"RB"):
        return [RecordedFrame(bytes(data), 0)]
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise RecordingError(
            f"neither UTF-8 text (byte {exc.start} is not) nor a raw frame (starting 'RB')"
        ) from None
    out: list[RecordedFrame] = []
    for number, raw_line in enumerate(text.splitlines(), 1):
        stripped = raw_line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        if len(stripped) > MAX_LINE_CHARS:
            raise RecordingError(
                f"{len(stripped)} characters, more than {MAX_LINE_CHARS} (no frame is that long)",
                line=number,
            )
        if stripped.startswith("{"):
            out.append(_log_record(stripped, number))
        else:
            out.append(RecordedFrame(parse_hex(stripped, line=number), number))
    if not out:
        raise RecordingError("no frame in the input (only blank lines and comments)")
    return out


def _log_record(text: str, line: int) -> RecordedFrame:
    try:
        record: Any = json.loads(text)
    except (ValueError, RecursionError):  # JSONDecodeError, or nested past Python's limit
        raise RecordingError("not a radio-log record (a JSON object)", line=line) from None
    if not isinstance(record, dict):
        raise RecordingError("not a radio-log record (a JSON object)", line=line)
    unknown = set(record) - _LOG_KEYS
    if unknown:
        raise RecordingError(
            f"unknown key(s) {sorted(unknown)[:5]}; a record has {sorted(_LOG_KEYS)}", line=line
        )
    if not isinstance(record.get("hex"), str):
        raise RecordingError("'hex' is missing or not a string", line=line)
    t_ms = record.get("t_ms")
    if t_ms is not None and (
        isinstance(t_ms, bool) or not isinstance(t_ms, int) or not 0 <= t_ms <= _T_MS_MAX
    ):
        raise RecordingError(f"'t_ms' must be integer Unix ms in [0, {_T_MS_MAX}]", line=line)
    rssi = record.get("rssi_dbm")
    if rssi is not None and (
        isinstance(rssi, bool) or not isinstance(rssi, int | float) or not -1000 <= rssi <= 1000
    ):  # a comparison, not math.isfinite: that overflows on a 400-digit integer
        raise RecordingError("'rssi_dbm' must be a number in [-1000, 1000] dBm or null", line=line)
    return RecordedFrame(
        parse_hex(record["hex"], line=line),
        line,
        t_ms,
        None if rssi is None else float(rssi),
    )


def log_record(frame: bytes, t_ms: int, rssi_dbm: float) -> str:
    """One radio-log line (JSON, no newline) for a received frame."""
    rssi = None if not math.isfinite(rssi_dbm) else round(rssi_dbm, 2)
    return json.dumps({"t_ms": t_ms, "rssi_dbm": rssi, "hex": frame.hex()}, separators=(",", ":"))
