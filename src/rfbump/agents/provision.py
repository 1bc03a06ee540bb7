"""Provisioning for test sites, the HIL rig and demos: a root, an RSU key and its certificate.

A real road authority keeps its root key offline and issues certificates with
``rfbump beacon issue-cert``; this helper does the same steps in one call for
a throw-away site (the HIL rig, the integration tests, a bench demo).
"""

from __future__ import annotations

import pathlib
import time
from dataclasses import dataclass

from rfbump import paper
from rfbump import protocol as p


@dataclass(frozen=True)
class SiteKeys:
    """Paths of a provisioned test site's files (PEM)."""

    root_public: pathlib.Path
    rsu_key: pathlib.Path
    rsu_certificate: pathlib.Path


def provision_site(
    directory: str | pathlib.Path,
    *,
    rsu_id: int = 7,
    valid_s: int = 30 * 86400,
    min_zone_speed_kmh: float = 5.0,
    max_zone_length_m: float = 4 * paper.ZONE_LENGTH_M,
    region: p.Region | None = None,
) -> SiteKeys:
    """Create a root key pair, an RSU key and the RSU's certificate under ``directory``.

    The root's private key is written too (``root.key.pem``) so that a test
    can issue more certificates or revocations; a real site never has it.
    ``region`` bounds where the RSU may name positions (none: anywhere).
    """
    d = pathlib.Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    root = p.generate_private_key()
    rsu = p.generate_private_key()
    now = int(time.time())
    cert = p.issue_certificate(
        root,
        rsu_id=rsu_id,
        rsu_public_key=rsu,
        not_before_s=now - 3600,
        not_after_s=now + valid_s,
        permissions=p.Permissions(min_zone_speed_kmh, max_zone_length_m, region),
    )
    keys = SiteKeys(d / "root.pub.pem", d / f"rsu{rsu_id}.key.pem", d / f"rsu{rsu_id}.cert.pem")
    (d / "root.key.pem").write_bytes(p.private_key_to_pem(root))
    keys.root_public.write_bytes(p.public_key_to_pem(root))
    keys.rsu_key.write_bytes(p.private_key_to_pem(rsu))
    keys.rsu_certificate.write_bytes(p.certificate_to_pem(cert))
    for path in (d / "root.key.pem", keys.rsu_key):
        path.chmod(0o600)
    return keys
