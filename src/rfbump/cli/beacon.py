"""``rfbump beacon``: keys, certificates, and beacon frames from the command line.

Kept as one file (over 800 lines): the subcommands share their key, certificate,
geometry and receiver options and the way they report a bad one; apart, each would
repeat them.

Subcommands::

    rfbump beacon keygen --out rsu.pem                 # P-256 key pair (private file mode 0600)
    rfbump beacon issue-cert --root root.pem --rsu-key rsu.pub.pem --rsu-id 7 --out rsu.cert \
        [--region-lat-deg 6.6547 --region-lon-deg 3.4036 --region-radius-m 2000]
    rfbump beacon encode --rsu-id 7 --seq 1 --key rsu.pem --cert rsu.cert     # prints hex
        [--zone-lat-deg .. --zone-lon-deg .. --rsu-lat-deg .. --rsu-lon-deg ..
         --marker-distance-m ..]          # unsigned: a second line, the geometry frame
    rfbump beacon decode HEX [HEX ...] [--trust root.pub.pem] [--cert rsu.cert] [--json]
        [--receiver-lat-deg .. --receiver-lon-deg ..]   # refuse zones far from the receiver
    rfbump beacon decode --input frames.log [--trust ...]     # a file of frames, or - for stdin
    rfbump beacon record --port 47474 --out frames.log        # a radio log of received frames

Private keys are written with mode 0600, never overwritten without
``--force``, and never printed. Numbers are read strictly: ASCII digits only,
finite (no ``nan``, ``inf``, ``1e999``); a bad one is one line naming the option.
"""

from __future__ import annotations

import json
import os
import pathlib
import sys
import time
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Any

import typer

from rfbump.cli._common import strict_number
from rfbump.errors import ConfigError, ParameterError, RfBumpError

if TYPE_CHECKING:
    from rfbump import protocol as p

# The paper's defaults (zone speed 6 km/h, zone length 20 m, RSU 80 m before the
# zone) live in rfbump.paper; they are read there when the commands run.

beacon_app = typer.Typer(
    rich_markup_mode=None,
    help="Beacon frames: keys, certificates, encode and decode.",
    no_args_is_help=True,
)


def register(app: typer.Typer) -> None:
    """Add the ``beacon`` command group to the ``rfbump`` application."""
    app.add_typer(beacon_app, name="beacon")


# ----------------------------------------------------------------- key files
def write_private_key(path: pathlib.Path, key: p.PrivateKey, *, force: bool = False) -> None:
    """Write a private key as PEM with mode 0600 (created so; never world-readable).

    Refuses to overwrite an existing file unless ``force``; then the new key is
    written to a temporary file (mode 0600) and renamed over the old one, so a
    failure never leaves a half-written key.
    """
    from rfbump import protocol as p

    data = p.private_key_to_pem(key)
    if path.exists() and not force:
        raise ParameterError(str(path), "exists", "a new file (use --force to replace it)")
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except OSError as exc:
        raise ConfigError(f"cannot write private key: {exc.strerror}", file=str(path)) from None
    done = False
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o600)  # in case the umask or the file system changed it
        os.replace(tmp, path)
        done = True
    except OSError as exc:
        raise ConfigError(f"cannot write private key: {exc.strerror}", file=str(path)) from None
    finally:
        if not done:
            tmp.unlink(missing_ok=True)


def write_public_file(path: pathlib.Path, data: bytes, *, force: bool = False) -> None:
    """Write a public file (public key, certificate); refuse to overwrite unless ``force``."""
    if path.exists() and not force:
        raise ParameterError(str(path), "exists", "a new file (use --force to replace it)")
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise ConfigError(f"cannot write: {exc.strerror}", file=str(path)) from None


def read_file(path: pathlib.Path, what: str) -> bytes:
    """Read a key or certificate file, as one clear error if it cannot be read."""
    try:
        return path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"cannot read {what}: {exc.strerror}", file=str(path)) from None


def load_private_key(path: pathlib.Path) -> p.PrivateKey:
    """Load a PEM private key file (warns on stderr if others can read it)."""
    from rfbump import protocol as p

    data = read_file(path, "private key")
    if os.stat(path).st_mode & 0o077:
        print(f"rfbump: warning: {path} is readable by others (chmod 600 it)", file=sys.stderr)
    return p.load_private_key_pem(data, source=str(path))


def load_public_key(path: pathlib.Path) -> p.PublicKey:
    """Load a PEM public key file (a private key file yields its public half)."""
    from rfbump import protocol as p

    return p.load_public_key_pem(read_file(path, "public key"), source=str(path))


def _emit(as_json: bool, data: dict[str, Any], lines: list[str]) -> None:
    if as_json:
        typer.echo(json.dumps(data, indent=2))
    else:
        for line in lines:
            typer.echo(line)


def _iso_ms(time_ms: int) -> str:
    try:
        return datetime.fromtimestamp(time_ms / 1000, UTC).isoformat(timespec="milliseconds")
    except (OverflowError, OSError, ValueError):
        return "out of datetime range"


# ------------------------------------------------------------------ keygen
@beacon_app.command()
def keygen(
    out: pathlib.Path = typer.Option(..., "--out", "-o", help="Private key file to write (PEM)."),
    public: pathlib.Path | None = typer.Option(
        None, "--public", help="Public key file (default: OUT with .pub.pem)."
    ),
    force: bool = typer.Option(False, "--force", help="Replace existing files."),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
) -> None:
    """Generate a P-256 key pair (a road-authority root or an RSU key)."""
    from rfbump import protocol as p

    pub_path = public if public is not None else out.with_name(out.stem + ".pub.pem")
    if pub_path.exists() and not force:
        raise ParameterError(str(pub_path), "exists", "a new file (use --force to replace it)")
    key = p.generate_private_key()
    write_private_key(out, key, force=force)
    write_public_file(pub_path, p.public_key_to_pem(key), force=force)
    kid = p.key_id(key).hex()
    _emit(
        as_json,
        {"private_key": str(out), "public_key": str(pub_path), "key_id": kid},
        [
            f"private key: {out} (mode 0600; keep it secret)",
            f"public key:  {pub_path}",
            f"key id:      {kid}",
        ],
    )


def _num_option(flag: str, help_text: str, metavar: str = "NUMBER") -> Any:
    """An optional number option, read as text and parsed strictly (:func:`strict_number`)."""
    return typer.Option(None, flag, metavar=metavar, help=help_text)


# -------------------------------------------------------------- issue-cert
def _parse_time_s(text: str, option: str) -> int:
    """Unix seconds from an integer or an ISO 8601 date/time (UTC if no zone)."""
    try:
        return int(text)
    except ValueError:
        pass
    try:
        dt = datetime.fromisoformat(text)
    except ValueError:
        raise ParameterError(option, text, "Unix seconds or an ISO 8601 date/time") from None
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=UTC)
    return int(dt.timestamp())


@beacon_app.command("issue-cert")
def issue_cert(
    root: pathlib.Path = typer.Option(..., "--root", help="Road authority's root private key."),
    rsu_key: pathlib.Path = typer.Option(
        ..., "--rsu-key", help="The RSU's public key (PEM; a private key file also works)."
    ),
    rsu_id: int = typer.Option(..., "--rsu-id", help="RSU identifier (0 .. 2^32-1)."),
    out: pathlib.Path = typer.Option(..., "--out", "-o", help="Certificate file to write."),
    not_before: str | None = typer.Option(
        None, "--not-before", help="Start of validity: Unix s or ISO date (default: now)."
    ),
    days: float = typer.Option(365.0, "--days", help="Validity period [days]."),
    min_speed_kmh: float | None = typer.Option(
        None, "--min-speed-kmh", help="Lowest zone speed allowed [km/h] (default: paper, 6)."
    ),
    max_zone_length_m: float | None = typer.Option(
        None, "--max-zone-length-m", help="Longest zone allowed [m] (default: paper, 20)."
    ),
    region_lat_deg: str | None = _num_option(
        "--region-lat-deg",
        "Centre of the region the RSU may name positions in, WGS84 [deg] (with "
        "--region-lon-deg and --region-radius-m; none of them: anywhere).",
        "DEG",
    ),
    region_lon_deg: str | None = _num_option(
        "--region-lon-deg", "The region's centre, longitude [deg].", "DEG"
    ),
    region_radius_m: str | None = _num_option(
        "--region-radius-m", "The region's radius [m], 1 .. 65535.", "M"
    ),
    force: bool = typer.Option(False, "--force", help="Replace an existing certificate file."),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
) -> None:
    """Issue an RSU certificate signed by the root key."""
    from rfbump import paper
    from rfbump import protocol as p

    start_s = int(time.time()) if not_before is None else _parse_time_s(not_before, "--not-before")
    if not 0 < days <= 36_500:
        raise ParameterError("--days", days, "(0, 36500]")
    permissions = p.Permissions(
        paper.BUMP_SPEED_KMH if min_speed_kmh is None else min_speed_kmh,
        paper.ZONE_LENGTH_M if max_zone_length_m is None else max_zone_length_m,
        _region(region_lat_deg, region_lon_deg, region_radius_m),
    )
    cert = p.issue_certificate(
        load_private_key(root),
        rsu_id=rsu_id,
        rsu_public_key=load_public_key(rsu_key),
        not_before_s=start_s,
        not_after_s=start_s + round(days * 86_400),
        permissions=permissions,
    )
    write_public_file(out, p.certificate_to_pem(cert), force=force)
    info = _certificate_dict(cert)
    _emit(
        as_json,
        {"certificate": str(out), **info},
        [f"certificate: {out}", *(f"  {k}: {v}" for k, v in info.items())],
    )


def _region(lat: str | None, lon: str | None, radius: str | None) -> p.Region | None:
    """The certificate's region from the three options (all or none)."""
    from rfbump import protocol as p

    given = [v is not None for v in (lat, lon, radius)]
    if not any(given):
        return None
    if not all(given):
        raise ParameterError(
            "--region-lat-deg/--region-lon-deg/--region-radius-m",
            "only some given",
            "all three, or none (no region: anywhere)",
        )
    values = {
        name: strict_number(option, text)
        for name, option, text in (
            ("lat_deg", "--region-lat-deg", lat),
            ("lon_deg", "--region-lon-deg", lon),
            ("radius_m", "--region-radius-m", radius),
        )
    }
    try:
        return p.Region(**values)  # type: ignore[arg-type]
    except ParameterError as exc:
        option = "--region-" + exc.name.removeprefix("region.").replace("_", "-")
        raise ParameterError(option, exc.value, exc.allowed) from None


def _certificate_dict(cert: p.Certificate) -> dict[str, Any]:
    region = cert.permissions.region
    return {
        "digest": cert.digest.hex(),
        "rsu_id": cert.rsu_id,
        "public_key": cert.public_key.hex(),
        "not_before_s": cert.not_before_s,
        "not_after_s": cert.not_after_s,
        "not_before": _iso_ms(cert.not_before_s * 1000),
        "not_after": _iso_ms(cert.not_after_s * 1000),
        "min_zone_speed_kmh": cert.permissions.min_zone_speed_kmh,
        "max_zone_length_m": cert.permissions.max_zone_length_m,
        "region": None
        if region is None
        else {"lat_deg": region.lat_deg, "lon_deg": region.lon_deg, "radius_m": region.radius_m},
    }


# ------------------------------------------------------------------ encode


@beacon_app.command()
def encode(
    rsu_id: int = typer.Option(..., "--rsu-id", help="RSU identifier."),
    seq: int = typer.Option(..., "--seq", help="Sequence number (must increase per RSU)."),
    settings: pathlib.Path | None = typer.Option(
        None, "--settings", help="RSU settings file (TOML/JSON, as `rfbump rsu` uses)."
    ),
    time_ms: int | None = typer.Option(
        None, "--time-ms", help="Generation time, Unix ms (default: now)."
    ),
    zone_speed_kmh: str | None = _num_option("--zone-speed-kmh", "[km/h]"),
    zone_length_m: str | None = _num_option("--zone-length-m", "[m]"),
    zone_offset_m: str | None = _num_option("--zone-offset-m", "RSU to zone [m]"),
    bearing_deg: str | None = _num_option(
        "--bearing-deg", "Carriageway bearing [deg]; omit for both."
    ),
    zone_lat_deg: str | None = _num_option(
        "--zone-lat-deg", "Surveyed zone start, WGS84 latitude [deg] (at most 7 decimals)."
    ),
    zone_lon_deg: str | None = _num_option("--zone-lon-deg", "Zone start, longitude [deg]."),
    rsu_lat_deg: str | None = _num_option("--rsu-lat-deg", "RSU antenna, latitude [deg]."),
    rsu_lon_deg: str | None = _num_option("--rsu-lon-deg", "RSU antenna, longitude [deg]."),
    marker_distance_m: str | None = _num_option(
        "--marker-distance-m", "Distance from the RSU's marker to the zone start [m]."
    ),
    max_zone_distance_m: str | None = _num_option(
        "--max-zone-distance-m",
        "Refuse a zone start farther than this from the RSU position [m] (default and "
        "largest: 1000).",
    ),
    valid_for_s: str | None = _num_option("--valid-for-s", "Settings hold for [s] (default 60)."),
    disabled: bool = typer.Option(False, "--disabled", help="Announce the zone as disabled."),
    test_mode: bool = typer.Option(False, "--test-mode", help="Set the test-mode flag."),
    key: pathlib.Path | None = typer.Option(
        None, "--key", help="RSU private key: secured profile (else compact, unsigned)."
    ),
    cert: pathlib.Path | None = typer.Option(None, "--cert", help="The RSU's certificate."),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
) -> None:
    """Encode one beacon and print it as hex (secured with --key/--cert, else compact).

    A compact beacon has no room for the geometry: when it has any, a second
    line is the RSU's geometry frame.
    """
    from rfbump import paper
    from rfbump import protocol as p
    from rfbump.protocol.frame import NO_GEOMETRY
    from rfbump.rsu.settings import MAX_ZONE_DISTANCE_M

    values: dict[str, Any] = {
        "enabled": not disabled,
        "zone_speed_kmh": paper.BUMP_SPEED_KMH,
        "zone_length_m": paper.ZONE_LENGTH_M,
        "zone_offset_m": paper.RSU_BEFORE_BUMP_M,
        "bearing_deg": None,
        **NO_GEOMETRY,
    }
    if settings is not None:
        from rfbump.rsu.settings import load_settings

        _refuse_agent_config(settings)
        s = load_settings(settings)
        values.update(
            enabled=s.enabled and not disabled,
            zone_speed_kmh=s.zone_speed_kmh,
            zone_length_m=s.zone_length_m,
            zone_offset_m=s.zone_offset_m,
            bearing_deg=None if s.carriageway is None else float(s.carriageway),
            zone_lat_deg=s.zone_lat_deg,
            zone_lon_deg=s.zone_lon_deg,
            rsu_lat_deg=s.rsu_lat_deg,
            rsu_lon_deg=s.rsu_lon_deg,
            marker_distance_m=s.announced_marker_m,
        )
    for name, given in (
        ("zone_speed_kmh", zone_speed_kmh),
        ("zone_length_m", zone_length_m),
        ("zone_offset_m", zone_offset_m),
        ("bearing_deg", bearing_deg),
        ("zone_lat_deg", zone_lat_deg),
        ("zone_lon_deg", zone_lon_deg),
        ("rsu_lat_deg", rsu_lat_deg),
        ("rsu_lon_deg", rsu_lon_deg),
        ("marker_distance_m", marker_distance_m),
    ):
        if given is not None:
            values[name] = strict_number("--" + name.replace("_", "-"), given)
    valid_s = strict_number("--valid-for-s", valid_for_s)
    valid_s = 60.0 if valid_s is None else valid_s
    limit = strict_number("--max-zone-distance-m", max_zone_distance_m)
    limit = MAX_ZONE_DISTANCE_M if limit is None else limit
    if not 0 < limit <= MAX_ZONE_DISTANCE_M:
        raise ParameterError("--max-zone-distance-m", limit, f"(0, {MAX_ZONE_DISTANCE_M:g}] m")
    t_ms = int(time.time() * 1000) if time_ms is None else time_ms
    if not 0 <= valid_s <= 4_294_967:
        raise ParameterError("--valid-for-s", valid_s, "[0, 4294967] s")
    beacon = p.Beacon(
        rsu_id=rsu_id,
        seq=seq,
        time_ms=t_ms,
        valid_until_ms=t_ms + round(valid_s * 1000),
        test_mode=test_mode,
        **values,
    )
    _check_zone_near_rsu(beacon, limit)
    if (key is None) != (cert is None):
        raise ParameterError(
            "--key/--cert", "only one given", "both (secured) or neither (compact)"
        )
    geometry = b""
    if key is None or cert is None:
        print(
            "rfbump: warning: COMPACT profile: CRC only, no signature; anyone can forge it. "
            "For closed test sites only.",
            file=sys.stderr,
        )
        frame = p.encode_compact(beacon.without_geometry())
        if beacon.has_geometry:
            geometry = p.GeometryFrame.of(beacon).to_bytes()
        profile = "compact"
    else:
        signer = p.Signer(load_private_key(key), p.load_certificate(read_file(cert, "certificate")))
        _check_permissions(beacon, signer.certificate)
        frame = p.encode_beacon(beacon, signer)
        profile = "secured"
    if as_json:
        out: dict[str, Any] = {"profile": profile, "bytes": len(frame), "hex": frame.hex()}
        if geometry:
            out["geometry"] = {"bytes": len(geometry), "hex": geometry.hex()}
        typer.echo(json.dumps(out))
    else:
        typer.echo(frame.hex())
        if geometry:
            typer.echo(geometry.hex())


def _check_zone_near_rsu(beacon: p.Beacon, limit_m: float) -> None:
    """Refuse a zone start farther from the RSU position than ``limit_m`` (a survey slip)."""
    from rfbump.protocol import distance_m

    zone, rsu = (beacon.zone_lat_deg, beacon.zone_lon_deg), (beacon.rsu_lat_deg, beacon.rsu_lon_deg)
    if None in zone or None in rsu:
        return
    d = distance_m(*rsu, *zone)  # type: ignore[arg-type]
    if d > limit_m:
        raise ParameterError(
            "--zone-lat-deg/--zone-lon-deg",
            zone,
            f"within {limit_m:g} m of the RSU position (--rsu-lat-deg/--rsu-lon-deg); "
            f"it is {d:.0f} m away",
        )


def _check_permissions(beacon: p.Beacon, cert: p.Certificate) -> None:
    """Refuse to sign what the certificate does not permit (every verifier would refuse it)."""
    from rfbump.errors import PermissionExceededError

    try:
        cert.permissions.check(beacon)
    except PermissionExceededError as exc:
        option = "/".join("--" + name.replace("_", "-") for name in exc.field.split("/"))
        raise ParameterError(
            option, exc.requested, f"{exc.allowed}, what this RSU's certificate permits"
        ) from None


def _refuse_agent_config(path: pathlib.Path) -> None:
    """An agent config (rsu.toml, with its [rsu] table) is not a settings file: say so."""
    import tomllib

    if path.suffix.lower() != ".toml":
        return
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return  # load_settings reports it
    if isinstance(data.get("rsu"), dict):
        hint = data["rsu"].get("settings_file")
        raise ConfigError(
            "this is an RSU agent config (it has an [rsu] table); --settings takes a "
            "settings file"
            + (f": this config's settings_file is {hint!r}" if isinstance(hint, str) else ""),
            file=str(path),
        )


# ------------------------------------------------------------------ decode
def _frame_dict(parsed: p.ParsedFrame, frame: bytes) -> dict[str, Any]:
    from rfbump import protocol as p

    msg = parsed.message
    crc = int.from_bytes(frame[-2:], "big")
    out: dict[str, Any] = {"bytes": len(frame), "version": frame[2] >> 4, "crc": f"{crc:#06x}"}
    if isinstance(msg, p.Beacon):
        raw = msg.to_raw()
        profile = parsed.profile
        out.update(
            type="beacon",
            profile=None if profile is None else profile.value,
            fields={
                "rsu_id": msg.rsu_id,
                "seq": msg.seq,
                "time_ms": msg.time_ms,
                "time_utc": _iso_ms(msg.time_ms),
                "zone_speed_kmh": msg.zone_speed_kmh,
                "zone_length_m": msg.zone_length_m,
                "zone_offset_m": msg.zone_offset_m,
                "bearing_deg": msg.bearing_deg,
                "valid_until_ms": msg.valid_until_ms,
                "enabled": msg.enabled,
                "test_mode": msg.test_mode,
                **{k: getattr(msg, k) for k in p.GEOMETRY_FIELDS},
            },
            raw=raw._asdict(),
        )
        if parsed.signer_digest:
            out["signer_digest"] = parsed.signer_digest.hex()
            out["signature"] = parsed.signature.hex()
    elif isinstance(msg, p.Certificate):
        out.update(type="certificate", fields=_certificate_dict(msg), signature=msg.signature.hex())
    elif isinstance(msg, p.GeometryFrame):
        block = frame[9:27]
        names = ("zone_lat_raw", "zone_lon_raw", "rsu_lat_raw", "rsu_lon_raw")
        raw_geometry = {n: int.from_bytes(block[4 * i : 4 * i + 4], "big", signed=True)
                        for i, n in enumerate(names)}  # fmt: skip
        raw_geometry["marker_raw"] = int.from_bytes(block[16:18], "big")
        out.update(
            type="geometry",
            fields={
                "rsu_id": msg.rsu_id,
                "time_mod_ms": msg.time_mod_ms,
                **{k: getattr(msg, k) for k in p.GEOMETRY_FIELDS},
            },
            raw=raw_geometry,
        )
    elif isinstance(msg, p.MarkerFrame):
        out.update(
            type="marker",
            fields={
                "rsu_id": msg.rsu_id,
                "distance_m": msg.distance_m,
                "zone_speed_kmh": msg.zone_speed_kmh,
                "zone_length_m": msg.zone_length_m,
                "seq": msg.seq,
            },
            raw={
                "distance_raw": int.from_bytes(frame[7:9], "big"),
                "speed_raw": frame[9],
                "length_raw": int.from_bytes(frame[10:12], "big"),
            },
        )
    else:
        out.update(
            type="revocation",
            fields={
                "issuer_id": msg.issuer_id.hex(),
                "this_update_ms": msg.this_update_ms,
                "this_update_utc": _iso_ms(msg.this_update_ms),
                "next_update_ms": msg.next_update_ms,
                "next_update_utc": _iso_ms(msg.next_update_ms),
                "digests": [d.hex() for d in msg.digests],
            },
            signature=msg.signature.hex(),
        )
    return out


def _frame_lines(info: dict[str, Any]) -> list[str]:
    kind = info["type"] if info["type"] != "beacon" else f"{info['profile']} beacon"
    lines = [f"{kind}: {info['bytes']} bytes, version {info['version']}, CRC {info['crc']} ok"]
    raw = info.get("raw", {})
    raw_of = {
        "zone_speed_kmh": ("speed_raw", "km/h"),
        "zone_length_m": ("length_raw", "m"),
        "zone_offset_m": ("offset_raw", "m"),
        "bearing_deg": ("bearing_raw", "deg"),
        "valid_until_ms": ("valid_for_ms", "ms"),
        "zone_lat_deg": ("zone_lat_raw", "position"),
        "zone_lon_deg": ("zone_lon_raw", "position"),
        "rsu_lat_deg": ("rsu_lat_raw", "position"),
        "rsu_lon_deg": ("rsu_lon_raw", "position"),
        "marker_distance_m": ("marker_raw", "m"),
        "distance_m": ("distance_raw", "m"),
    }
    when_none = {"bearing_deg": "both carriageways", "marker_distance_m": "no marker"}
    for name, value in info["fields"].items():
        if name in raw_of:
            raw_name, unit = raw_of[name]
            if value is None:
                shown = when_none.get(name, "unknown")
            elif unit == "ms":
                shown = f"{value} ms"
            elif unit == "position":
                shown = f"{value:.7f} deg"
            else:
                shown = f"{value:g} {unit}"
            lines.append(f"  {name:<20} {shown:<24} ({raw_name} = {raw[raw_name]})")
        else:
            lines.append(f"  {name:<20} {value}")
    if "signer_digest" in info:
        lines.append(f"  {'signer_digest':<20} {info['signer_digest']}")
    if "signature" in info:
        lines.append(f"  {'signature (r||s)':<20} {info['signature'][:32]}...")
    lines.append(f"  {'verified':<20} {info['verified']}")
    return lines


def _parse_hex(text: str) -> bytes:
    from rfbump.protocol.recording import RecordingError, parse_hex

    try:
        return parse_hex(text)
    except RecordingError:
        raise ParameterError("HEX", text[:40], "an even number of hex digits") from None


def _read_input(path: str) -> bytes:
    """The bytes of ``--input`` (``-``: standard input), at most MAX_INPUT_BYTES."""
    from rfbump.protocol.recording import MAX_INPUT_BYTES, RecordingError

    limit = MAX_INPUT_BYTES + 1
    try:
        if path == "-":
            data = sys.stdin.buffer.read(limit)
        else:
            with open(path, "rb") as fh:
                data = fh.read(limit)
    except OSError as exc:  # missing, a directory, unreadable
        raise ConfigError(f"cannot read frames: {exc.strerror}", file=path) from None
    if len(data) > MAX_INPUT_BYTES:
        raise RecordingError(f"{path}: larger than {MAX_INPUT_BYTES} bytes; split it")
    return data


def decode_records(
    recorded: list[Any],
    verifier: p.Verifier | None,
    now_ms: int | None,
    default_ms: int,
    where: str = "frame",
    position: tuple[float, float] | None = None,
) -> list[dict[str, Any]]:
    """Decode (and with a verifier, verify) frames read by ``parse_recording``, in order.

    Each frame is verified at ``now_ms`` if given, else at its radio-log
    record's own time, else at ``default_ms``. An error names the frame
    (``where`` and its line) when there are several. The fuzz harness drives
    this with arbitrary files. ``position`` is the receiver's (lat, lon) [deg]:
    the verifier refuses a beacon naming a zone far from it.
    """
    from rfbump import protocol as p
    from rfbump.protocol.recording import RecordingError

    results = []
    for rec in recorded:
        frame = rec.data
        at_ms = rec.t_ms if now_ms is None and rec.t_ms is not None else default_ms
        try:
            parsed = p.parse_frame(frame)
            if verifier is not None:
                verifier.process(frame, at_ms, position)
        except RfBumpError as exc:
            if len(recorded) == 1:
                raise
            raise RecordingError(f"{where} {rec.line}: {exc}") from exc
        info = _frame_dict(parsed, frame)
        if rec.t_ms is not None:
            info["received_ms"] = rec.t_ms
            info["rssi_dbm"] = rec.rssi_dbm
        info["verified"] = verifier is not None
        info["at_ms"] = at_ms
        results.append(info)
    return results


@beacon_app.command()
def decode(
    frames: list[str] | None = typer.Argument(
        None, metavar="[HEX]...", help="Frames as hex, in the order received."
    ),
    input_file: str | None = typer.Option(
        None,
        "--input",
        "-i",
        help="Read frames from this file (- for standard input): hex lines, a radio log of "
        "`rfbump beacon record`, or one raw binary frame.",
    ),
    trust: list[pathlib.Path] = typer.Option(
        [], "--trust", help="Trusted root public key (PEM); repeatable. Enables verification."
    ),
    cert: list[pathlib.Path] = typer.Option(
        [], "--cert", help="RSU certificate file to check and cache first; repeatable."
    ),
    now_ms: int | None = typer.Option(
        None,
        "--now-ms",
        help="Receiver time for verification, Unix ms (default: a radio-log record's own "
        "time, else now).",
    ),
    allow_compact: bool = typer.Option(
        False, "--allow-compact", help="Accept compact (unsigned) beacons when verifying."
    ),
    receiver_lat_deg: str | None = _num_option(
        "--receiver-lat-deg",
        "The receiver's own latitude [deg] (with --receiver-lon-deg and --trust): a "
        "beacon naming a zone far from it is refused (a relayed or replayed one).",
        "DEG",
    ),
    receiver_lon_deg: str | None = _num_option(
        "--receiver-lon-deg", "The receiver's own longitude [deg].", "DEG"
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the frames as JSON."),
) -> None:
    """Decode frames; with --trust also verify them (certificate frames are cached)."""
    from rfbump import protocol as p
    from rfbump.protocol.frame import U48_MAX
    from rfbump.protocol.recording import RecordedFrame, parse_recording

    if now_ms is not None and not 0 <= now_ms <= U48_MAX:
        raise ParameterError("--now-ms", now_ms, f"Unix milliseconds in [0, {U48_MAX}]")
    if frames and input_file is not None:
        raise ParameterError("--input", input_file, "either HEX arguments or --input, not both")
    if input_file is not None:
        recorded = parse_recording(_read_input(input_file))
    elif frames:
        recorded = [RecordedFrame(_parse_hex(text), i) for i, text in enumerate(frames, 1)]
    else:
        raise ParameterError("HEX", "none given", "frames as hex, or --input FILE (- for stdin)")
    verifier = None
    t_ms = int(time.time() * 1000) if now_ms is None else now_ms
    if trust:
        verifier = p.Verifier(
            [load_public_key(path) for path in trust], allow_compact=allow_compact
        )
        for path in cert:
            verifier.add_certificate(read_file(path, "certificate"), t_ms)
    elif cert:
        raise ParameterError("--cert", str(cert[0]), "only together with --trust")
    position = _receiver(receiver_lat_deg, receiver_lon_deg, verifier is not None)
    results = decode_records(
        recorded, verifier, now_ms, t_ms, "line" if input_file is not None else "frame", position
    )
    for info in results:
        if info["verified"] and not as_json:
            info["verified"] = (
                f"yes (against {len(trust)} trusted root(s) at t = {info['at_ms']} ms)"
            )
        elif not as_json:
            info["verified"] = "NOT VERIFIED (no --trust given)"
        del info["at_ms"]
    if as_json:
        typer.echo(json.dumps(results[0] if len(results) == 1 else results, indent=2))
    else:
        for info in results:
            for line in _frame_lines(info):
                typer.echo(line)


def _receiver(lat: str | None, lon: str | None, verifying: bool) -> tuple[float, float] | None:
    """The receiver's position from --receiver-lat-deg/--receiver-lon-deg (both or neither)."""
    if lat is None and lon is None:
        return None
    if lat is None or lon is None:
        raise ParameterError(
            "--receiver-lat-deg/--receiver-lon-deg", "only one given", "both, or neither"
        )
    if not verifying:
        raise ParameterError("--receiver-lat-deg", lat, "only together with --trust")
    la, lo = strict_number("--receiver-lat-deg", lat), strict_number("--receiver-lon-deg", lon)
    assert la is not None
    assert lo is not None
    if not -90 <= la <= 90:
        raise ParameterError("--receiver-lat-deg", la, "[-90, 90] degrees")
    if not -180 <= lo <= 180:
        raise ParameterError("--receiver-lon-deg", lo, "[-180, 180] degrees")
    return la, lo


# ------------------------------------------------------------------ record
@beacon_app.command()
def record(
    out: str = typer.Option(
        "-", "--out", "-o", help="Radio log to append to (- for standard output)."
    ),
    backend: str = typer.Option("udp", "--backend", help="Radio backend: udp or serial."),
    address: str = typer.Option("127.0.0.1", "--address", help="udp: address to listen on."),
    port: int = typer.Option(47474, "--port", help="udp: port."),
    mode: str = typer.Option("unicast", "--mode", help="udp: unicast, broadcast or multicast."),
    device: str | None = typer.Option(None, "--device", help="serial: port or pyserial URL."),
    count: int | None = typer.Option(None, "--count", min=1, help="Stop after this many frames."),
    duration_s: float | None = typer.Option(
        None, "--duration-s", help="Stop after this many seconds (default: until Ctrl-C)."
    ),
) -> None:
    """Record the frames a radio receives as a radio log (JSON lines), for `decode --input`."""
    import math

    from rfbump.backends.radio import open_radio
    from rfbump.protocol.recording import log_record

    if duration_s is not None and not (math.isfinite(duration_s) and duration_s > 0):
        raise ParameterError("--duration-s", duration_s, "(0, inf) s")
    options: dict[str, Any]
    if backend == "serial":
        options = {} if device is None else {"port": device}
    else:
        options = {"address": address, "port": port, "mode": mode, "listen": True}
    radio = open_radio(backend, **options)
    deadline = None if duration_s is None else time.monotonic() + duration_s
    n = 0
    try:
        sink = sys.stdout if out == "-" else open(out, "a", encoding="utf-8")  # noqa: SIM115
    except OSError as exc:
        radio.close()
        raise ConfigError(f"cannot write the radio log: {exc.strerror}", file=out) from None
    try:
        while count is None or n < count:
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                break
            msg = radio.recv(timeout_s=0.5 if left is None else min(0.5, left))
            if msg is None:
                continue
            sink.write(log_record(msg.data, int(msg.timestamp_s * 1000), msg.rssi_dbm) + "\n")
            sink.flush()
            n += 1
    except KeyboardInterrupt:
        pass
    finally:
        radio.close()
        if sink is not sys.stdout:
            sink.close()
    print(f"rfbump: recorded {n} frame(s)", file=sys.stderr)
