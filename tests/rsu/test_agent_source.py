"""The local settings source: change detection, settling, empty and missing files."""

from __future__ import annotations

import os
import pathlib

import pytest

from rfbump.agents.rsu_agent import LocalFileSource
from rfbump.errors import SettingsError, SettingsMissingError


def _touch(path: pathlib.Path, text: str, mtime_ns: int) -> None:
    path.write_text(text)
    os.utime(path, ns=(mtime_ns, mtime_ns))


def test_first_read_is_immediate_later_changes_settle(tmp_path: pathlib.Path) -> None:
    f = tmp_path / "s.toml"
    _touch(f, "version = 1\n", 10**18)
    src = LocalFileSource(f)
    first = src.poll()
    assert first is not None
    assert first.version == 1
    assert src.poll() is None  # unchanged
    _touch(f, "version = 2\n", 10**18 + 1)
    assert src.poll() is None  # changed: wait one poll for it to stand still
    second = src.poll()
    assert second is not None
    assert second.version == 2


def test_a_file_caught_mid_rewrite_is_never_applied(tmp_path: pathlib.Path) -> None:
    f = tmp_path / "s.toml"
    _touch(f, "version = 1\nzone_speed_kmh = 8.0\n", 10**18)
    src = LocalFileSource(f)
    assert src.poll() is not None
    _touch(f, "", 10**18 + 1)  # truncated ...
    assert src.poll() is None
    _touch(f, "version = 2\nzone_speed_kmh = 9.0\n", 10**18 + 2)  # ... and rewritten
    assert src.poll() is None
    got = src.poll()
    assert got is not None
    assert got.zone_speed_kmh == 9.0


def test_empty_and_missing_files(tmp_path: pathlib.Path) -> None:
    f = tmp_path / "s.toml"
    f.write_text("")
    with pytest.raises(SettingsError, match="empty file"):
        LocalFileSource(f).poll()
    src = LocalFileSource(tmp_path / "none.toml")
    with pytest.raises(SettingsMissingError, match="not found"):
        src.poll()
    assert src.poll() is None  # reported once, not every poll
