"""An RSU's permissions: from its certificate (the beacon protocol's), or given explicitly.

The permissions bound what the server accepts as desired settings
(:mod:`rfbump.server.validation`): ``min_zone_speed_kmh`` [km/h] and
``max_zone_length_m`` [m], and, when the certificate carries a region,
``region_lat_deg``, ``region_lon_deg`` [deg] and ``region_radius_m`` [m].
"""

from __future__ import annotations

from rfbump.errors import RfBumpError, SettingsRejectedError
from rfbump.server.schemas import RsuCreate


def certificate_permissions(
    text: str, rsu_id: int, trust_root_pem: str | None = None
) -> dict[str, float]:
    """Parse an RSU certificate (PEM or hex) and return its permissions.

    With ``trust_root_pem`` (the road authority's root public key, PEM) the
    certificate must also carry the root's valid signature.

    Raises
    ------
    SettingsRejectedError
        The certificate does not parse, is for another RSU, or is not signed by the root.
    """
    from rfbump.protocol import check_certificate, load_certificate, load_public_key_pem

    try:
        cert = load_certificate(text.encode("utf-8"))
    except (RfBumpError, ValueError) as exc:
        raise SettingsRejectedError("certificate", f"not a valid RSU certificate: {exc}") from None
    if int(cert.rsu_id) != rsu_id:
        raise SettingsRejectedError(
            "certificate", f"the certificate is for RSU {cert.rsu_id}, not RSU {rsu_id}"
        )
    if trust_root_pem is not None:
        root = load_public_key_pem(trust_root_pem.encode("ascii"), source="trust root")
        if not check_certificate(cert, root):
            raise SettingsRejectedError(
                "certificate", "not signed by the road authority's root key this server trusts"
            )
    p = cert.permissions
    out = {
        "min_zone_speed_kmh": float(p.min_zone_speed_kmh),
        "max_zone_length_m": float(p.max_zone_length_m),
    }
    if p.region is not None:
        out.update(
            region_lat_deg=p.region.lat_deg,
            region_lon_deg=p.region.lon_deg,
            region_radius_m=p.region.radius_m,
        )
    return out


def permissions_for(body: RsuCreate, trust_root_pem: str | None = None) -> dict[str, float]:
    """The permissions of a new RSU: its certificate's, else the explicit fields.

    Explicit fields given together with a certificate must agree with it.
    """
    explicit: dict[str, float] = {}
    if body.min_zone_speed_kmh is not None:
        explicit["min_zone_speed_kmh"] = float(body.min_zone_speed_kmh)
    if body.max_zone_length_m is not None:
        explicit["max_zone_length_m"] = float(body.max_zone_length_m)
    if body.certificate is None:
        return explicit
    perms = certificate_permissions(body.certificate, body.id, trust_root_pem)
    for key, value in explicit.items():
        if abs(perms[key] - value) > 1e-9:
            raise SettingsRejectedError(
                key, f"{value:g} disagrees with the certificate's {perms[key]:g}"
            )
    return perms
