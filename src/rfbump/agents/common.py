"""Plumbing shared by the RSU and IVU agents: JSON-lines logs, config files, stopping.

Logs are one JSON object per line (``{"ts": ..., "event": ..., ...}``), to
stdout by default or appended to a file, flushed line by line, so a crash
loses at most the line being written and ``jq`` or any log shipper can read
them as they come.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import signal
import sys
import threading
import time
import tomllib
from collections.abc import Mapping
from typing import IO, Any

from rfbump.errors import ConfigError


def jsonable(value: Any) -> Any:
    """``value`` made JSON-safe: NaN/inf -> null, numpy scalars -> Python, bytes -> hex."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if hasattr(value, "item") and callable(value.item):  # numpy scalars
        return jsonable(value.item())
    if isinstance(value, bytes):
        return value.hex()
    if isinstance(value, str | int | float | bool) or value is None:
        return value
    return str(value)


class JsonLog:
    """Append JSON-lines records to a stream or a file.

    Parameters
    ----------
    target
        ``"-"`` for stdout, ``"stderr"``, or a file path (appended to).
    component
        Added to every record as ``"component"`` (``"rsu"``, ``"ivu"``, ``"hil"``).
    """

    def __init__(self, target: str = "-", *, component: str) -> None:
        self.component = component
        self._lock = threading.Lock()
        self._own = False
        self._stream: IO[str]
        if target == "-":
            self._stream = sys.stdout
        elif target == "stderr":
            self._stream = sys.stderr
        else:
            path = pathlib.Path(target)
            path.parent.mkdir(parents=True, exist_ok=True)
            self._stream = path.open("a", encoding="utf-8", buffering=1)
            self._own = True

    def log(self, event: str, **fields: Any) -> dict[str, Any]:
        """Write one record; return it."""
        record = {"ts": round(time.time(), 4), "component": self.component, "event": event}
        record.update(fields)
        line = json.dumps(jsonable(record), separators=(",", ":"), allow_nan=False)
        with self._lock:
            try:
                self._stream.write(line + "\n")
                self._stream.flush()
            except (OSError, ValueError):
                pass  # a closed or broken log must never stop the agent
        return record

    def close(self) -> None:
        """Close the file (not stdout/stderr)."""
        if self._own:
            self._stream.close()


def load_toml(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a TOML config file; :class:`ConfigError` naming the file if unreadable."""
    p = pathlib.Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"cannot read: {exc.strerror}", file=str(p)) from exc
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"not valid TOML: {exc}", file=str(p)) from exc
    return data


def section(data: Mapping[str, Any], name: str, *, file: str) -> dict[str, Any]:
    """The table ``name`` of a config (empty if absent)."""
    value = data.get(name, {})
    if not isinstance(value, dict):
        raise ConfigError("expected a table", file=file, key=name)
    return dict(value)


def take(
    table: dict[str, Any],
    key: str,
    default: Any,
    kind: type | tuple[type, ...],
    *,
    file: str,
    where: str,
) -> Any:
    """Pop ``key`` from ``table`` (default if absent), checking its type."""
    if key not in table:
        return default
    value = table.pop(key)
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if float in kinds and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if isinstance(value, bool) and bool not in kinds:
        raise ConfigError(
            f"expected {kinds[0].__name__}, got {value!r}", file=file, key=f"{where}.{key}"
        )
    if not isinstance(value, kinds):
        raise ConfigError(
            f"expected {kinds[0].__name__}, got {value!r}", file=file, key=f"{where}.{key}"
        )
    return value


def no_leftovers(table: Mapping[str, Any], *, file: str, where: str) -> None:
    """Refuse unknown keys (a typo must not silently become a default)."""
    if table:
        raise ConfigError(f"unknown key(s) {sorted(table)}", file=file, key=where)


def resolve(base: pathlib.Path, value: str) -> pathlib.Path:
    """A path from a config file, relative to the file's directory."""
    p = pathlib.Path(value).expanduser()
    return p if p.is_absolute() else (base / p)


class StopFlag:
    """Set by SIGTERM/SIGINT (in the main thread) or by :meth:`set`; agents poll it.

    The signal handler only sets an attribute: it takes no lock. Setting the
    :class:`threading.Event` from the handler could deadlock, since the handler
    runs in the main thread, and that thread may hold the event's lock inside
    :meth:`wait`. The Python documentation warns against locks in signal
    handlers. In the HIL rig, an RSU agent hung there on SIGTERM, logged no
    ``stop`` and was killed after the 10 s grace. :meth:`wait` therefore sleeps
    in slices of at most ``SIGNAL_POLL_S``."""

    SIGNAL_POLL_S = 0.1

    def __init__(self, *, install_signals: bool = True) -> None:
        self._event = threading.Event()
        self._signalled = False
        if install_signals and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                signal.signal(sig, self._handler)

    def _handler(self, signum: int, frame: object) -> None:
        self._signalled = True

    def set(self) -> None:
        """Ask the agent to stop."""
        self._event.set()

    def is_set(self) -> bool:
        """Whether a stop was asked for."""
        return self._signalled or self._event.is_set()

    def wait(self, timeout_s: float) -> bool:
        """Sleep up to ``timeout_s`` or until stopped; return whether stopped."""
        end = time.monotonic() + max(0.0, timeout_s)
        while not self.is_set():
            left = end - time.monotonic()
            if left <= 0.0:
                break
            self._event.wait(min(left, self.SIGNAL_POLL_S))
        return self.is_set()
