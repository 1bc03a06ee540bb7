"""Entry point of the ``rfbump`` command.

Errors: an :class:`~rfbump.errors.RfBumpError` (or a usage error) becomes one
line on stderr and exit code 2; the traceback is shown only with ``--debug``.
"""

from __future__ import annotations

import importlib
import os
import sys

import typer

from rfbump.errors import RfBumpError

try:  # Typer >= 0.20 vendors Click as typer._click; older Typer uses Click itself.
    from typer._click import exceptions as _cli_exc
except ImportError:  # pragma: no cover - depends on the installed Typer
    from click import exceptions as _cli_exc  # type: ignore[no-redef]

_NO_ARGS_IS_HELP = getattr(_cli_exc, "NoArgsIsHelpError", ())

# Subcommand modules, in the order ``--help`` lists them. A module that is not
# part of this checkout yet is skipped (each registers its own commands).
SUBCOMMAND_MODULES: tuple[str, ...] = (
    "demo",
    "reproduce",
    "link_budget",
    "plan",
    "beacon",
    "replay",
    "simulate",
    "sweep",
    "sites",
    "evaluate",
    "rsu",
    "ivu",
    "hil",
    "serve",
    "user",
    "sumo",
)

_DEBUG_ENV = "RFBUMP_DEBUG"


def build_app() -> typer.Typer:
    """Create the Typer application with every available subcommand registered."""
    app = typer.Typer(
        rich_markup_mode=None,
        name="rfbump",
        help="Radio-frequency speed bumps: model, simulator and system software.",
        no_args_is_help=True,
        add_completion=False,
        pretty_exceptions_enable=False,
        context_settings={"help_option_names": ["-h", "--help"]},
    )

    @app.callback()
    def _root(
        debug: bool = typer.Option(False, "--debug", help="Show full tracebacks on errors."),
    ) -> None:
        if debug:
            os.environ[_DEBUG_ENV] = "1"

    for name in SUBCOMMAND_MODULES:
        try:
            module = importlib.import_module(f"rfbump.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"rfbump.cli.{name}":
                continue
            raise
        module.register(app)
    return app


def main(argv: list[str] | None = None) -> None:
    """Run the CLI; exit 0 on success, 2 on bad input, 1 on other failures."""
    args = sys.argv[1:] if argv is None else argv
    debug = "--debug" in args or os.environ.get(_DEBUG_ENV) == "1"
    app = build_app()
    command = typer.main.get_command(app)
    try:
        # Not standalone: usage errors come back here and are printed as one
        # plain line (Typer's rich error box spans five lines).
        rv = command.main(args=args, prog_name="rfbump", standalone_mode=False)
    except _NO_ARGS_IS_HELP as exc:
        exc.show()  # `rfbump` alone: the help text
        sys.exit(exc.exit_code)
    except _cli_exc.UsageError as exc:
        where = exc.ctx.command_path if exc.ctx is not None else "rfbump"
        print(f"rfbump: error: {exc.format_message()} (see '{where} --help')", file=sys.stderr)
        sys.exit(exc.exit_code)
    except _cli_exc.ClickException as exc:
        print(f"rfbump: error: {exc.format_message()}", file=sys.stderr)
        sys.exit(exc.exit_code)
    except typer.Abort:
        print("rfbump: aborted", file=sys.stderr)
        sys.exit(1)
    except RfBumpError as exc:
        if debug:
            raise
        print(f"rfbump: error: {exc}", file=sys.stderr)
        sys.exit(2)
    if isinstance(rv, int) and rv != 0:
        sys.exit(rv)
