"""The README's commands still run.

Every ``rfbump ...`` line of the README's ``sh`` code blocks is extracted
(continuation lines joined, comments dropped). Each sub-command it names must
exist (``--help`` succeeds); the cheap ones run for real, as written, in a
temporary folder. ``python -m rfbump --help`` lists every command of the
README's command table, and the table lists every command the CLI has.
"""

from __future__ import annotations

import os
import pathlib
import re
import shlex
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
README = ROOT / "README.md"

#: Commands run for real, as the README writes them: quick, and only writing
#: into the current folder (the test's temporary one).
#: Pages linked before they land (none now).
PENDING_PAGES: frozenset[str] = frozenset()
RUN_FOR_REAL = ("reproduce", "link-budget", "plan", "sites", "simulate --list-scenarios")
#: Sub-commands that take a second word (a command group).
GROUPS = ("beacon", "rsu", "ivu", "user")


def readme_commands() -> list[str]:
    """The ``rfbump`` command lines of the README's ``sh`` blocks."""
    text = README.read_text(encoding="utf-8")
    out: list[str] = []
    for block in re.findall(r"```sh\n(.*?)```", text, flags=re.S):
        joined = re.sub(r"\\\n\s*", " ", block)
        for line in joined.splitlines():
            line = line.split("  #")[0].strip()
            if line.startswith("rfbump "):
                out.append(line)
    return out


def subcommand(line: str) -> list[str]:
    """The command path of a line: ``["reproduce"]``, ``["user", "add"]``."""
    words = shlex.split(line)[1:]
    return words[:2] if words[0] in GROUPS else words[:1]


def _run(args: list[str], cwd: pathlib.Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src"), "COLUMNS": "120"}
    return subprocess.run(
        [sys.executable, "-m", "rfbump", *args],
        cwd=cwd, env=env, capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip


def test_the_readme_has_commands_for_every_reader() -> None:
    lines = readme_commands()
    named = {" ".join(subcommand(line)) for line in lines}
    for needed in ("reproduce", "plan", "evaluate", "simulate", "sweep", "sumo", "rsu run",
                   "ivu run", "hil", "serve", "user add"):  # fmt: skip
        assert needed in named, needed


@pytest.mark.parametrize("path", sorted({" ".join(subcommand(x)) for x in readme_commands()}))
def test_each_subcommand_named_exists(path: str, tmp_path: pathlib.Path) -> None:
    result = _run([*path.split(), "--help"], tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "Usage:" in result.stdout


@pytest.mark.parametrize(
    "line", [x for x in readme_commands() if any(x[7:].startswith(c) for c in RUN_FOR_REAL)]
)
def test_cheap_commands_run_as_written(line: str, tmp_path: pathlib.Path) -> None:
    result = _run(shlex.split(line)[1:], tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr


def test_help_lists_every_command_and_the_table_has_them_all(tmp_path: pathlib.Path) -> None:
    result = _run(["--help"], tmp_path)
    assert result.returncode == 0, result.stderr
    listed = set(re.findall(r"^\s{2}([a-z][a-z-]+)\s", result.stdout.split("Commands:")[1], re.M))
    table = README.read_text(encoding="utf-8").split("## Commands")[1].split("\n## ")[0]
    in_table = set(re.findall(r"^\| `rfbump ([a-z-]+)`", table, re.M))
    assert listed, result.stdout
    assert in_table == listed, (sorted(in_table - listed), sorted(listed - in_table))


def test_the_readme_stays_a_guide() -> None:
    text = README.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 400
    assert "<!-- FIGURES: filled by the lead from the frozen-code evaluation -->" in text or (
        "## Safety figures" in text
    )
    for link in re.findall(r"\]\(((?:docs/|CHANGELOG|CONTRIBUTING)[^)#]*)\)", text):
        assert (ROOT / link).exists() or link in PENDING_PAGES, link


def test_links_between_the_docs_resolve() -> None:
    """Every relative link of README.md, CONTRIBUTING.md and docs/ names a file that exists."""
    pages = [ROOT / "README.md", ROOT / "CONTRIBUTING.md", *sorted((ROOT / "docs").rglob("*.md"))]
    broken = []
    for page in pages:
        for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text(encoding="utf-8")):
            path = target.split("#")[0]
            if not path or re.match(r"[a-z]+:", path):
                continue
            resolved = (page.parent / path).resolve()
            if not resolved.exists() and str(resolved.relative_to(ROOT)) not in PENDING_PAGES:
                broken.append(f"{page.relative_to(ROOT)}: {target}")
    assert not broken, broken
