"""``rfbump rsu``: the roadside unit's agent (``run``) and its status (``status``)."""

from __future__ import annotations

import json
import pathlib
from typing import Annotated

import typer

rsu_app = typer.Typer(
    rich_markup_mode=None, help="The roadside unit (RSU) agent.", no_args_is_help=True
)

ConfigOpt = Annotated[
    pathlib.Path, typer.Option("--config", "-c", help="The RSU's config file (rsu.toml).")
]


def build_settings_source(
    config: object, server: str | None = None, credentials: pathlib.Path | None = None
) -> object:
    """The settings source for this run: the server, else the local settings file (or none).

    The management server's sync client plugs in here (``--server``): it is a
    :class:`rfbump.agents.rsu_agent.SettingsSource` like the local file.
    """
    from rfbump.agents.rsu_agent import LocalFileSource, NoSettingsSource, RsuConfig

    assert isinstance(config, RsuConfig)
    if credentials is not None or server is not None:  # issue 7: the server's sync client
        return _server_source(config, server, credentials)
    if config.settings_file is not None:
        return LocalFileSource(config.settings_file)
    return NoSettingsSource()


@rsu_app.command()
def run(
    config: ConfigOpt,
    duration: Annotated[
        float | None,
        typer.Option(help="Stop after this many seconds (default: run until SIGTERM)."),
    ] = None,
    server: Annotated[
        str | None,
        typer.Option(help="Management server URL (default: the one in --credentials)."),
    ] = None,
    credentials: Annotated[
        pathlib.Path | None,
        typer.Option(help="Device credentials file from `rfbump rsu register`."),
    ] = None,
) -> None:
    """Run the RSU agent: signed beacons, certificate frames, status, JSON-lines logs."""
    from rfbump.agents.rsu_agent import RsuAgent, RsuConfig, SettingsSource

    cfg = RsuConfig.from_file(config)
    source = build_settings_source(cfg, server, credentials)
    assert isinstance(source, SettingsSource)
    agent = RsuAgent(cfg, source=source)
    agent.run(duration_s=duration)


@rsu_app.command()
def status(
    config: ConfigOpt,
    as_json: Annotated[bool, typer.Option("--json", help="Print the status as JSON.")] = False,
) -> None:
    """Show the last status the agent wrote (health, settings, beacons, battery)."""
    from rfbump.agents.rsu_agent import RsuConfig, read_status

    st = read_status(RsuConfig.from_file(config))
    if as_json:
        typer.echo(json.dumps(st, indent=2))
    else:
        pw = st.get("power", {})
        s = st.get("settings", {})
        typer.echo(
            f"RSU {st.get('rsu_id')}: {st.get('health')}"
            f" ({'beaconing zone' if st.get('active') else 'beaconing disabled'},"
            f" updated {st.get('age_s')} s ago)\n"
            f"  settings v{st.get('settings_version')}: {s.get('zone_speed_kmh')} km/h over"
            f" {s.get('zone_length_m')} m, {len(s.get('schedule', []))} schedule window(s),"
            f" {s.get('timezone')}\n"
            f"  beacons sent {st.get('beacons_sent')}, next seq {st.get('next_seq')},"
            f" radio errors {st.get('radio', {}).get('errors')}\n"
            f"  battery {100 * float(pw.get('soc', 0)):.1f} % ({pw.get('mode')}),"
            f" solar {pw.get('solar_w')} W, load {pw.get('load_w')} W"
        )
        if st.get("settings_error"):
            typer.echo(f"  settings error: {st['settings_error']}")


# --- issue 7: the management server (sync client and provisioning) ---------------------


def _server_source(config: object, server: str | None, credentials: pathlib.Path | None) -> object:
    """The server-backed settings source (``--server`` / ``--credentials``)."""
    from rfbump.agents.rsu_agent import RsuConfig
    from rfbump.errors import CredentialsError
    from rfbump.rsu.sync import Credentials, make_server_source

    assert isinstance(config, RsuConfig)
    if credentials is None:
        raise CredentialsError("--server needs --credentials FILE (see `rfbump rsu register`)")
    creds = Credentials.load(credentials)
    if creds.rsu_id != config.rsu_id:
        raise CredentialsError(
            f"{credentials}: credentials of RSU {creds.rsu_id}, but the config is RSU "
            f"{config.rsu_id}"
        )
    if server is not None:
        creds = Credentials(server.rstrip("/"), creds.rsu_id, creds.credential)
    return make_server_source(
        creds, config.state_dir, telemetry_interval_s=config.telemetry_interval_s
    )


@rsu_app.command("register")
def register_rsu(
    rsu_id: Annotated[int, typer.Option("--id", min=0, max=2**32 - 1, help="The beacon's rsu_id.")],
    name: Annotated[str, typer.Option(help="A name operators recognise.")],
    out: Annotated[
        pathlib.Path, typer.Option(help="Credentials file to write (mode 0600).")
    ] = pathlib.Path("rsu-credentials.json"),
    server: Annotated[str, typer.Option(help="Management server URL.")] = "http://127.0.0.1:8000",
    user: Annotated[str, typer.Option(help="An admin account.")] = "admin",
    password_file: Annotated[
        pathlib.Path | None,
        typer.Option(help="File holding the admin password (default: $RFBUMP_ADMIN_PASSWORD)."),
    ] = None,
    road: Annotated[str, typer.Option(help="Road name.")] = "",
    carriageway: Annotated[str, typer.Option(help="Carriageway label, e.g. northbound.")] = "",
    latitude: Annotated[
        float | None, typer.Option(min=-90, max=90, help="Site latitude [deg].")
    ] = None,
    longitude: Annotated[
        float | None, typer.Option(min=-180, max=180, help="Site longitude [deg].")
    ] = None,
    certificate: Annotated[
        pathlib.Path | None, typer.Option(help="The RSU's certificate (PEM) for its permissions.")
    ] = None,
) -> None:
    """Create an RSU on the server (as an admin) and save its one-time device credential."""
    import os

    from rfbump.errors import CredentialsError
    from rfbump.rsu.sync import register_device

    if password_file is not None:
        try:
            password = password_file.read_text(encoding="utf-8").strip()
        except OSError as exc:
            raise CredentialsError(f"{password_file}: cannot read: {exc.strerror}") from None
    else:
        password = os.environ.get("RFBUMP_ADMIN_PASSWORD", "")
        if not password:
            password = typer.prompt(f"password of {user}", hide_input=True)
    if out.exists():
        raise CredentialsError(f"{out}: exists; refusing to overwrite a device credential")
    body: dict[str, object] = {"id": rsu_id, "name": name, "road": road, "carriageway": carriageway}
    if latitude is not None and longitude is not None:
        body.update(latitude_deg=latitude, longitude_deg=longitude)
    if certificate is not None:
        try:
            body["certificate"] = certificate.read_text(encoding="ascii")
        except (OSError, UnicodeDecodeError) as exc:
            raise CredentialsError(f"{certificate}: cannot read the certificate: {exc}") from None
    creds = register_device(server, user, password, body, out)
    typer.echo(f"registered RSU {creds.rsu_id} on {creds.server}; credential saved to {out}")


def register(app: typer.Typer) -> None:
    """Add the ``rsu`` command group."""
    app.add_typer(rsu_app, name="rsu")
