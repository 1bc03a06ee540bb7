"""The CLI's entry point: help, unknown options, errors."""

from __future__ import annotations

import subprocess
import sys


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "rfbump", *args], capture_output=True, text=True, check=False
    )


def test_help_lists_commands() -> None:
    result = run("--help")
    assert result.returncode == 0
    assert "rfbump" in result.stdout


def test_unknown_option_is_exit_2_without_traceback() -> None:
    result = run("--no-such-option")
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert "--no-such-option" in result.stderr


def test_help_keeps_the_units_in_brackets() -> None:
    # Rich markup read "[km/h]" and "[dB]" as style tags and dropped them.
    result = run("simulate", "--help")
    assert result.returncode == 0
    assert "speed [km/h]" in result.stdout
    assert "sigma [dB]" in result.stdout
    assert "[dBm]" in run("link-budget", "--help").stdout
