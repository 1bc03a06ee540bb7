"""Throughput of the beacon codec and verifier on one core.

Measures, each over a fixed wall-clock budget:

- ``encode_per_s``: secured beacons encoded and signed per second (``Signer.sign_beacon``);
- ``decode_per_s``: secured beacons decoded per second (``parse_frame``: length, CRC, ranges);
- ``verify_per_s``: secured beacons decoded *and* fully verified per second
  (``Verifier.verify``: freshness, cached certificate, permissions, replay
  window, ECDSA P-256 signature), every frame a new sequence number;
- the baseline measured in the same run: bare ECDSA P-256 verifications per
  second with a pre-parsed key (``cryptography``/OpenSSL), the floor under
  ``verify_per_s``; and compact encodes/decodes.

Frame sizes are reported in ``frame_bytes``. Run::

    python benchmarks/bench_protocol.py [--seconds 1.0] [--json]

Rates are per CPU second of the benchmark process, pinned to one core (what
one core delivers); ``verify_per_wall_s`` and ``baseline_ecdsa_verify_per_wall_s``
give the wall-clock rates too, which drop when other processes share the core.
The target is 10,000 verified beacons per second per core.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable

from cryptography.hazmat.primitives import hashes
from cryptography.hazmat.primitives.asymmetric import ec

from rfbump import protocol as p

T0_MS = 1_800_000_000_000
TARGET_VERIFY_PER_S = 10_000


def _rate(fn: Callable[[int], object], seconds: float) -> tuple[float, float]:
    """Calls of ``fn(i)`` per CPU second and per wall second, over about ``seconds``.

    The CPU-time rate is what one core delivers while this process runs on it;
    the wall-clock rate also counts the time other processes took the core
    away, so on a shared, loaded machine it is lower and noisier.
    """
    warmup = 200
    for i in range(warmup):
        fn(i)
    n = 0
    wall0, cpu0 = time.perf_counter(), time.process_time()
    deadline = wall0 + seconds
    while True:
        for _ in range(500):
            fn(warmup + n)
            n += 1
        wall = time.perf_counter()
        if wall >= deadline:
            cpu = time.process_time() - cpu0
            return n / max(cpu, 1e-9), n / (wall - wall0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=1.0, help="budget per figure [s]")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one core

    root = p.private_key_from_int(0x5EED_0001)
    rsu = p.private_key_from_int(0x5EED_0002)
    cert = p.issue_certificate(
        root,
        rsu_id=7,
        rsu_public_key=rsu,
        not_before_s=T0_MS // 1000 - 86_400,
        not_after_s=T0_MS // 1000 + 86_400,
        permissions=p.Permissions(6.0, 20.0),
    )
    signer = p.Signer(rsu, cert)

    def beacon(seq: int) -> p.Beacon:
        return p.Beacon(
            rsu_id=7,
            seq=seq,
            time_ms=T0_MS,
            zone_speed_kmh=6.0,
            zone_length_m=20.0,
            zone_offset_m=80.0,
            valid_until_ms=T0_MS + 60_000,
            bearing_deg=92.5,
        )

    template = beacon(0)
    n_frames = 4096
    secured = [signer.sign_beacon(beacon(i)) for i in range(n_frames)]
    compact = p.encode_compact(template)

    encode, _ = _rate(lambda i: signer.sign_beacon(template), args.seconds)
    encode_compact, _ = _rate(lambda i: p.encode_compact(template), args.seconds)
    decode, _ = _rate(lambda i: p.parse_frame(secured[i % n_frames]), args.seconds)
    decode_compact, _ = _rate(lambda i: p.parse_frame(compact), args.seconds)

    # Verification needs a fresh sequence number every time: sign enough frames
    # up front, and start a new verifier (cert cached) whenever they run out.
    state = {"v": p.Verifier([root.public_key()])}
    state["v"].add_certificate(cert)

    def verify(i: int) -> object:
        if i % n_frames == 0 and i:
            state["v"] = p.Verifier([root.public_key()])
            state["v"].add_certificate(cert)
        return state["v"].verify(secured[i % n_frames], T0_MS + 1)

    verify_rate, verify_wall = _rate(verify, args.seconds)

    pub = rsu.public_key()
    msg = secured[0][:37]
    der = rsu.sign(msg, ec.ECDSA(hashes.SHA256()))
    algorithm = ec.ECDSA(hashes.SHA256())
    baseline, baseline_wall = _rate(lambda i: pub.verify(der, msg, algorithm), args.seconds)

    frame_bytes = {
        "beacon_compact": len(compact),
        "beacon_secured": len(secured[0]),
        "certificate": len(cert.to_bytes()),
        "revocation_1": p.revocation_bytes(1),
        "revocation_4": p.revocation_bytes(4),
    }
    result = {
        "encode_per_s": round(encode),
        "decode_per_s": round(decode),
        "verify_per_s": round(verify_rate),
        "frame_bytes": frame_bytes,
        "baseline_ecdsa_verify_per_s": round(baseline),
        "verify_per_wall_s": round(verify_wall),
        "baseline_ecdsa_verify_per_wall_s": round(baseline_wall),
        "encode_compact_per_s": round(encode_compact),
        "decode_compact_per_s": round(decode_compact),
        "verify_overhead_us": round(1e6 / verify_rate - 1e6 / baseline, 1),
        "target_verify_per_s": TARGET_VERIFY_PER_S,
        "meets_target": verify_rate >= TARGET_VERIFY_PER_S,
    }
    if args.json:
        print(json.dumps(result))
        return
    print("rfbump beacon protocol, one core (rates per CPU second of this process)")
    print(f"  encode (secured, signs)  {encode:12,.0f} /s")
    print(f"  encode (compact)         {encode_compact:12,.0f} /s")
    print(f"  decode (secured)         {decode:12,.0f} /s")
    print(f"  decode (compact)         {decode_compact:12,.0f} /s")
    print(f"  verify (decode + checks) {verify_rate:12,.0f} /s   target {TARGET_VERIFY_PER_S:,} /s")
    print(f"  baseline: bare ECDSA P-256 verify {baseline:,.0f} /s")
    print(
        f"  per wall-clock second (shared machine): verify {verify_wall:,.0f} /s, "
        f"bare ECDSA {baseline_wall:,.0f} /s"
    )
    print(f"  verifier overhead over bare ECDSA: {result['verify_overhead_us']} us per beacon")
    print("  frame bytes: " + ", ".join(f"{k} {v}" for k, v in frame_bytes.items()))


if __name__ == "__main__":
    main()
