"""``rfbump ivu``: the in-vehicle unit's agent (``run``) and its status (``status``)."""

from __future__ import annotations

import json
import pathlib
import time
from typing import Annotated

import typer

ivu_app = typer.Typer(
    rich_markup_mode=None, help="The in-vehicle unit (IVU) agent.", no_args_is_help=True
)

ConfigOpt = Annotated[
    pathlib.Path, typer.Option("--config", "-c", help="The IVU's config file (ivu.toml).")
]


@ivu_app.command()
def run(
    config: ConfigOpt,
    duration: Annotated[
        float | None, typer.Option(help="Stop after this many seconds (default: until SIGTERM).")
    ] = None,
) -> None:
    """Run the IVU agent: frames, vehicle bus and GNSS -> the controller -> the limiter."""
    from rfbump.agents.ivu_agent import IvuAgent, IvuConfig

    IvuAgent(IvuConfig.from_file(config)).run(duration_s=duration)


@ivu_app.command()
def status(
    config: ConfigOpt,
    as_json: Annotated[bool, typer.Option("--json", help="Print the status as JSON.")] = False,
) -> None:
    """Show the last status the agent wrote (state, limit, alarm, GNSS, frames by verdict)."""
    from rfbump.agents.ivu_agent import IvuConfig
    from rfbump.errors import AgentError

    cfg = IvuConfig.from_file(config)
    path = cfg.state_dir / "status.json"
    try:
        st = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise AgentError(f"{path}: no readable status (has the agent run?): {exc}") from exc
    st["age_s"] = round(time.time() - float(st.get("updated_s", 0)), 3)
    if st["age_s"] > max(5.0, 5 * cfg.status_interval_s):
        st["health"] = "down"
    if as_json:
        typer.echo(json.dumps(st, indent=2))
        return
    gnss = st.get("gnss")
    if gnss is None:
        gnss_line = "none configured"
    elif gnss.get("valid"):
        gnss_line = f"{gnss['backend']}: fix, sigma {gnss['sigma_m']:.1f} m"
    else:
        gnss_line = f"{gnss['backend']} ({gnss.get('state')}): no usable fix ({gnss.get('reason')})"
    typer.echo(
        f"IVU: {st['health']} (updated {st['age_s']} s ago), state {st['state']},"
        f" limit {st['limit_kmh']} km/h, restored {st['restored']}\n"
        f"  alarm (GNSS and radio disagree): {'ON' if st.get('alarm') else 'off'},"
        f" {st.get('alarms', 0)} so far\n"
        f"  GNSS: {gnss_line}\n"
        f"  frames: " + ", ".join(f"{k} {v}" for k, v in sorted(st.get("counts", {}).items()))
    )


def register(app: typer.Typer) -> None:
    """Add the ``ivu`` command group."""
    app.add_typer(ivu_app, name="ivu")
