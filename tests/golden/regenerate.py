"""Regenerate the golden vectors in this folder (run only when the format changes on purpose).

    python tests/golden/regenerate.py

Inputs are fixed: the committed test keys in keys/ (test fixtures only, never
used anywhere real), fixed times and settings, and RFC 6979 deterministic ECDSA
(so the signatures, too, are reproducible byte for byte).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib

from rfbump import protocol as p

HERE = pathlib.Path(__file__).resolve().parent
T0_MS = 1_800_000_000_000  # 2027-01-15T08:00:00Z
NOT_BEFORE_S = 1_790_000_000
NOT_AFTER_S = 1_810_000_000


def key(name: str) -> p.PrivateKey:
    return p.load_private_key_pem((HERE / "keys" / f"{name}.pem").read_bytes())


def vectors() -> dict[str, dict[str, object]]:
    root, rsu = key("root"), key("rsu")
    cert = p.issue_certificate(
        root,
        rsu_id=7,
        rsu_public_key=rsu,
        not_before_s=NOT_BEFORE_S,
        not_after_s=NOT_AFTER_S,
        permissions=p.Permissions(
            min_zone_speed_kmh=6.0,
            max_zone_length_m=20.0,
            region=p.Region(lat_deg=6.6547, lon_deg=3.4036, radius_m=2000),
        ),
        deterministic=True,
    )
    signer = p.Signer(rsu, cert, deterministic=True)
    region = cert.permissions.region
    assert region is not None
    beacon = p.Beacon(
        rsu_id=7,
        seq=1,
        time_ms=T0_MS,
        zone_speed_kmh=6.0,
        zone_length_m=20.0,
        zone_offset_m=80.0,
        valid_until_ms=T0_MS + 60_000,
        bearing_deg=92.5,
        zone_lat_deg=6.6546686,  # 80 m along the bearing from the RSU
        zone_lon_deg=3.4043228,
        rsu_lat_deg=6.6547,
        rsu_lon_deg=3.4036,
        marker_distance_m=150.0,
    )
    compact = p.Beacon(
        rsu_id=0xDEADBEEF,
        seq=4_000_000_000,
        time_ms=T0_MS + 123,
        zone_speed_kmh=12.0,
        zone_length_m=6553.5,
        zone_offset_m=-3276.8,
        valid_until_ms=T0_MS + 123 + 0xFFFFFFFF,
        bearing_deg=None,
        enabled=False,
        test_mode=True,
    )
    # Every extreme of the geometry frame's ranges (no place on a road).
    geometry = p.GeometryFrame(
        rsu_id=0xDEADBEEF,
        time_mod_ms=(T0_MS + 123) % 65536,
        zone_lat_deg=-90.0,
        zone_lon_deg=180.0,
        rsu_lat_deg=90.0,
        rsu_lon_deg=-179.9999999,
        marker_distance_m=6553.4,
    )
    marker = p.MarkerFrame(
        rsu_id=7, distance_m=150.0, seq=65535, zone_speed_kmh=7.5, zone_length_m=25.5
    )
    rev = p.issue_revocation(
        root,
        (cert.digest, bytes.fromhex("0123456789abcdef")),
        this_update_ms=T0_MS,
        next_update_ms=T0_MS + 7 * 86_400_000,
        deterministic=True,
    )

    def beacon_fields(b: p.Beacon) -> dict[str, object]:
        return {
            "rsu_id": b.rsu_id,
            "seq": b.seq,
            "time_ms": b.time_ms,
            "zone_speed_kmh": b.zone_speed_kmh,
            "zone_length_m": b.zone_length_m,
            "zone_offset_m": b.zone_offset_m,
            "valid_until_ms": b.valid_until_ms,
            "bearing_deg": b.bearing_deg,
            "enabled": b.enabled,
            "test_mode": b.test_mode,
            **{k: getattr(b, k) for k in p.GEOMETRY_FIELDS},
        }

    return {
        "beacon_secured": {
            "hex": p.encode_beacon(beacon, signer).hex(),
            "fields": beacon_fields(beacon),
            "signer_digest": cert.digest.hex(),
            "verify_at_ms": T0_MS + 10,
        },
        "beacon_compact": {
            "hex": p.encode_beacon(compact).hex(),
            "fields": beacon_fields(compact),
        },
        "certificate": {
            "hex": cert.to_bytes().hex(),
            "fields": {
                "rsu_id": cert.rsu_id,
                "public_key": cert.public_key.hex(),
                "not_before_s": cert.not_before_s,
                "not_after_s": cert.not_after_s,
                "min_zone_speed_kmh": cert.permissions.min_zone_speed_kmh,
                "max_zone_length_m": cert.permissions.max_zone_length_m,
                "region": dataclasses.asdict(region),
                "digest": cert.digest.hex(),
                "root_key_id": p.key_id(root).hex(),
            },
        },
        "geometry": {
            "hex": geometry.to_bytes().hex(),
            "fields": dataclasses.asdict(geometry),
            "verify_at_ms": T0_MS + 123 + 10,
        },
        "marker": {
            "hex": marker.to_bytes().hex(),
            "fields": dataclasses.asdict(marker),
        },
        "revocation": {
            "hex": rev.to_bytes().hex(),
            "fields": {
                "issuer_id": rev.issuer_id.hex(),
                "this_update_ms": rev.this_update_ms,
                "next_update_ms": rev.next_update_ms,
                "digests": [d.hex() for d in rev.digests],
            },
        },
    }


def main() -> None:
    data = vectors()
    for name, vector in data.items():
        (HERE / f"{name}.hex").write_text(str(vector["hex"]) + "\n", encoding="ascii")
    (HERE / "vectors.json").write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    print("wrote", ", ".join(f"{name}.hex" for name in data), "and vectors.json")


if __name__ == "__main__":
    main()
