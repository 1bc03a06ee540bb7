"""Where the zone is: the geometry block, the geometry and marker frames, the certificate's
region, and the verifier's checks on them (region, receiver position, pairing, markers)."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from protocol_support import NOT_AFTER_S, NOT_BEFORE_S, T0_MS, make_beacon, with_crc

from rfbump import errors
from rfbump import protocol as p
from rfbump.protocol import position

FAST = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
#: The golden site: the RSU on the Lagos-Ibadan Expressway, its zone 80 m east.
SITE = {
    "zone_lat_deg": 6.6546686,
    "zone_lon_deg": 3.4043228,
    "rsu_lat_deg": 6.6547,
    "rsu_lon_deg": 3.4036,
    "marker_distance_m": 150.0,
}
NEAR = (6.6550, 3.4030)  # a vehicle 100 m west of the RSU
ABUJA = (9.0765, 7.3986)  # 516 km away


def surveyed(**changes: object) -> p.Beacon:
    return make_beacon(**{**SITE, **changes})


@pytest.fixture(scope="module")
def regional(root_key: p.PrivateKey, rsu_key: p.PrivateKey) -> p.Signer:
    cert = p.issue_certificate(
        root_key,
        rsu_id=7,
        rsu_public_key=rsu_key,
        not_before_s=NOT_BEFORE_S,
        not_after_s=NOT_AFTER_S,
        permissions=p.Permissions(6.0, 20.0, p.Region(6.6547, 3.4036, 500)),
        deterministic=True,
    )
    return p.Signer(rsu_key, cert)


def regional_verifier(root_key: p.PrivateKey, signer: p.Signer, **kwargs: object) -> p.Verifier:
    v = p.Verifier([root_key.public_key()], **kwargs)  # type: ignore[arg-type]
    v.add_certificate(signer.certificate, T0_MS)
    return v


# ------------------------------------------------------------------------- the codec
positions = st.one_of(
    st.just((None, None)),
    st.tuples(
        st.integers(-900_000_000, 900_000_000).map(lambda r: r / 1e7),
        st.integers(-1_799_999_999, 1_800_000_000).map(lambda r: r / 1e7),
    ),
)
markers = st.one_of(st.none(), st.integers(0, 65534).map(lambda r: r / 10))


@FAST
@given(zone=positions, rsu=positions, marker=markers, seq=st.integers(0, 2**32 - 1))
def test_secured_beacons_round_trip_every_geometry(
    zone: tuple, rsu: tuple, marker: float | None, seq: int, signer: p.Signer
) -> None:
    b = make_beacon(seq=seq, zone_lat_deg=zone[0], zone_lon_deg=zone[1], rsu_lat_deg=rsu[0],
                    rsu_lon_deg=rsu[1], marker_distance_m=marker)  # fmt: skip
    frame = p.encode_beacon(b, signer)
    assert len(frame) == p.SECURED_BEACON_BYTES
    assert p.decode_frame(frame) == b
    assert p.Beacon.from_raw(b.to_raw()) == b
    g = p.GeometryFrame.of(b)
    assert p.decode_frame(g.to_bytes()) == g
    assert b.without_geometry().with_geometry(g) == b


@FAST
@given(
    rsu_id=st.integers(0, 2**32 - 1),
    raw=st.integers(0, 65534),
    seq=st.integers(0, 65535),
    speed=st.integers(0, 240),
    length=st.integers(0, 65535),
)
def test_marker_frames_round_trip(rsu_id: int, raw: int, seq: int, speed: int, length: int) -> None:
    m = p.MarkerFrame(rsu_id, raw / 10, seq, speed / 2, length / 10)
    frame = m.to_bytes()
    assert len(frame) == p.MARKER_FRAME_BYTES == 16
    assert p.decode_frame(frame) == m


@pytest.mark.parametrize(
    ("field", "value", "allowed"),
    [
        ("zone_speed_kmh", 120.5, "km/h in [0, 120]"),
        ("zone_speed_kmh", 7.25, "multiples of 0.5"),
        ("zone_speed_kmh", math.nan, "km/h"),
        ("zone_length_m", -0.1, "m in [0, 6553.5]"),
        ("zone_length_m", math.inf, "m in [0, 6553.5]"),
    ],
)
def test_a_marker_frame_names_a_zone_the_beacon_could(
    field: str, value: float, allowed: str
) -> None:
    with pytest.raises(errors.ParameterError, match=field) as err:
        p.MarkerFrame(7, 150.0, 1, **{field: value})  # type: ignore[arg-type]
    assert allowed in str(err.value)


def test_a_marker_frame_with_a_speed_beyond_120_kmh_on_the_wire_is_refused() -> None:
    frame = bytearray(p.MarkerFrame(7, 150.0, 1).to_bytes())
    frame[9] = 241  # speed_raw: 120.5 km/h
    with pytest.raises(errors.ValueOutOfRangeError, match="speed_raw"):
        p.decode_frame(with_crc(bytes(frame[:-2])))


def test_unknown_is_expressible_and_is_the_default() -> None:
    b = make_beacon()
    assert not b.has_geometry
    raw = b.to_raw()
    assert (raw.zone_lat_raw, raw.zone_lon_raw) == (900_000_001, 1_800_000_001)
    assert raw.marker_raw == 0xFFFF
    frame = p.encode_beacon(b, None)
    assert p.decode_frame(frame) == b  # compact: no geometry at all on the wire


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("zone_lat_deg", float("nan")),
        ("zone_lat_deg", float("inf")),
        ("zone_lat_deg", 90.0000001),
        ("zone_lat_deg", True),
        ("zone_lat_deg", "6.5"),
        ("zone_lat_deg", 6.65466861),
        ("zone_lon_deg", -180.0),
        ("zone_lon_deg", 180.0000001),
        ("zone_lon_deg", 1e308),
        ("rsu_lat_deg", -1e308),
        ("marker_distance_m", -0.1),
        ("marker_distance_m", 6553.5),  # 0xFFFF is "no marker"
        ("marker_distance_m", 150.05),
    ],
)
def test_geometry_the_wire_cannot_carry_is_refused_naming_the_field(
    field: str, value: object
) -> None:
    with pytest.raises(errors.ParameterError) as info:
        surveyed(**{field: value})
    assert info.value.name == field


@pytest.mark.parametrize("missing", ["zone_lon_deg", "rsu_lat_deg"])
def test_latitude_and_longitude_go_together(missing: str) -> None:
    with pytest.raises(errors.ParameterError, match="together") as info:
        surveyed(**{missing: None})
    assert info.value.name == missing


def test_a_compact_beacon_refuses_geometry_rather_than_drop_it() -> None:
    with pytest.raises(errors.ParameterError, match="geometry frame") as info:
        p.encode_compact(surveyed())
    assert info.value.name == "zone_lat_deg"
    assert len(p.encode_compact(surveyed().without_geometry())) == 31


@pytest.mark.parametrize(
    ("offset", "value", "field"),
    [
        (29, 900_000_002, "zone_lat_raw"),
        (29, -900_000_001, "zone_lat_raw"),
        (33, -1_800_000_000, "zone_lon_raw"),  # -180: not a value, 180 is
        (33, 1_800_000_001, "zone_lon_raw"),  # unknown longitude with a known latitude
        (37, 900_000_001, "rsu_lat_raw"),  # unknown latitude with a known longitude
    ],
)
def test_raw_positions_out_of_range_are_refused(
    offset: int, value: int, field: str, signer: p.Signer
) -> None:
    frame = bytearray(p.encode_beacon(surveyed(), signer))
    struct.pack_into(">i", frame, offset, value)
    with pytest.raises(errors.ValueOutOfRangeError) as info:
        p.parse_frame(with_crc(bytes(frame[:-2])))
    assert info.value.field == field


def test_a_marker_frame_without_a_distance_is_refused() -> None:
    frame = bytearray(p.MarkerFrame(7, 150.0, 1).to_bytes())
    struct.pack_into(">H", frame, 7, 0xFFFF)
    with pytest.raises(errors.ValueOutOfRangeError) as info:
        p.parse_frame(with_crc(bytes(frame[:-2])))
    assert info.value.field == "distance_raw"


def test_a_geometry_frames_time_is_known_modulo_65536_ms() -> None:
    g = p.GeometryFrame.of(make_beacon(time_ms=T0_MS))
    assert g.time_mod_ms == T0_MS % 65536
    assert g.age_ms(T0_MS + 1500) == 1500
    assert g.age_ms(T0_MS - 30) == -30
    assert g.age_ms(T0_MS + 65536 + 7) == 7  # a whole period later looks fresh: 65.5 s alias
    with pytest.raises(errors.ParameterError):
        p.GeometryFrame(7, 65536)


def test_certificate_regions_round_trip_and_bad_raw_regions_are_refused(
    regional: p.Signer, certificate: p.Certificate
) -> None:
    cert = regional.certificate
    assert p.decode_frame(cert.to_bytes()) == cert
    assert cert.permissions.region == p.Region(6.6547, 3.4036, 500)
    assert p.decode_frame(certificate.to_bytes()) == certificate  # and no region
    for offset, fmt, value, field in (
        (59, ">H", 0, "region_radius_m"),  # a centre needs a radius
        (51, ">i", 900_000_001, "region_lat_raw"),  # half unknown
        (51, ">i", 900_000_002, "region_lat_raw"),
    ):
        frame = bytearray(cert.to_bytes())
        struct.pack_into(fmt, frame, offset, value)
        with pytest.raises(errors.ValueOutOfRangeError) as info:
            p.parse_frame(with_crc(bytes(frame[:-2])))
        assert info.value.field == field
    frame = bytearray(certificate.to_bytes())
    struct.pack_into(">H", frame, 59, 10)  # a radius without a centre
    with pytest.raises(errors.ValueOutOfRangeError, match="region_radius_m"):
        p.parse_frame(with_crc(bytes(frame[:-2])))
    for bad in ({"radius_m": 0}, {"radius_m": 65536}, {"radius_m": 10.5}, {"lat_deg": 91.0}):
        with pytest.raises(errors.ParameterError):
            p.Region(**{"lat_deg": 6.6, "lon_deg": 3.4, "radius_m": 10, **bad})  # type: ignore[arg-type]


def test_distance_is_the_haversine_on_the_mean_earth() -> None:
    # one degree of a meridian on a sphere of the IUGG mean radius: 2 pi R / 360
    assert position.distance_m(0.0, 0.0, 1.0, 0.0) == pytest.approx(111_195.08, abs=0.01)
    assert position.distance_m(6.6547, 3.4036, 6.6547, 3.4036) == 0.0
    assert position.distance_m(0.0, 179.9, 0.0, -179.9) == pytest.approx(22_239, abs=1)


# -------------------------------------------------------------------- the verifier
def test_a_zone_outside_the_certificates_region_is_refused(
    root_key: p.PrivateKey, regional: p.Signer
) -> None:
    v = regional_verifier(root_key, regional)
    assert v.verify(regional.sign_beacon(surveyed()), T0_MS).zone_lat_deg == 6.6546686
    far = surveyed(seq=101, zone_lat_deg=6.66, zone_lon_deg=3.4036)  # 590 m north
    with pytest.raises(errors.ZoneOutsideRegionError, match="zone_lat_deg/zone_lon_deg") as info:
        v.verify(regional.sign_beacon(far), T0_MS)
    assert isinstance(info.value, errors.PermissionExceededError)
    assert info.value.distance_m == pytest.approx(590, abs=2)
    assert "within 500 m of (6.6547000, 3.4036000)" in str(info.value)
    rsu_far = surveyed(seq=102, rsu_lat_deg=6.6447, rsu_lon_deg=3.4036)
    with pytest.raises(errors.ZoneOutsideRegionError, match="rsu_lat_deg"):
        v.verify(regional.sign_beacon(rsu_far), T0_MS)
    # an enabled beacon must say where its zone is; a disabled one naming nothing may not
    with pytest.raises(errors.ZoneOutsideRegionError, match="names no zone position"):
        v.verify(regional.sign_beacon(make_beacon(seq=103)), T0_MS)
    off = make_beacon(seq=104, enabled=False)
    assert v.verify(regional.sign_beacon(off), T0_MS) == off
    assert v.replay.last_seq(7) == 104  # the refused ones did not advance the window


def test_a_beacon_relayed_far_from_its_zone_is_refused(
    root_key: p.PrivateKey, signer: p.Signer, verifier: p.Verifier
) -> None:
    frame = p.encode_beacon(surveyed(), signer)
    with pytest.raises(errors.ZoneTooFarError) as info:
        verifier.verify(frame, T0_MS, position=ABUJA)
    assert info.value.distance_m == pytest.approx(516_000, rel=0.01)
    assert "at most 6000 m allowed" in str(info.value)
    assert verifier.replay.last_seq(7) is None  # refused before anything advanced
    assert verifier.verify(frame, T0_MS, position=NEAR).seq == 100
    # an IVU that learns its position later checks the beacon it holds
    verifier.check_position(surveyed(), *NEAR)
    with pytest.raises(errors.ZoneTooFarError):
        verifier.check_position(surveyed(), *ABUJA)
    # a beacon naming no position cannot be checked: the IVU falls back to the offset
    assert verifier.verify(p.encode_beacon(make_beacon(seq=101), signer), T0_MS, ABUJA)


def test_the_relay_distance_is_configurable(root_key: p.PrivateKey, signer: p.Signer) -> None:
    v = p.Verifier([root_key.public_key()], max_zone_distance_m=50.0)
    v.add_certificate(signer.certificate, T0_MS)
    with pytest.raises(errors.ZoneTooFarError, match="at most 50 m"):
        v.verify(p.encode_beacon(surveyed(), signer), T0_MS, position=NEAR)
    for bad in (0.0, -1.0, float("nan"), float("inf"), True):
        with pytest.raises(errors.ParameterError, match="max_zone_distance_m"):
            p.Verifier([], max_zone_distance_m=bad)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "where",
    [(91.0, 3.4), (6.6, 181.0), (float("nan"), 3.4), (6.6, float("inf")), (True, 3.4),
     ("6.6", 3.4), (6.6,), [6.6, 3.4]],
)  # fmt: skip
def test_a_bad_receiver_position_is_a_parameter_error(
    where: object, signer: p.Signer, verifier: p.Verifier
) -> None:
    with pytest.raises(errors.ParameterError, match="position"):
        verifier.verify(p.encode_beacon(surveyed(), signer), T0_MS, position=where)  # type: ignore[arg-type]
    assert verifier.replay.last_seq(7) is None


def test_a_compact_beacon_is_paired_with_its_rsus_fresh_geometry_frame(
    root_key: p.PrivateKey,
) -> None:
    v = p.Verifier([root_key.public_key()], allow_compact=True)
    b = surveyed()
    geometry = p.GeometryFrame.of(b).to_bytes()
    assert not v.verify(p.encode_compact(b.without_geometry()), T0_MS).has_geometry
    assert v.process(geometry, T0_MS + 5) == p.GeometryFrame.of(b)
    paired = v.verify(p.encode_compact(make_beacon(seq=101, time_ms=T0_MS + 100)), T0_MS + 100)
    assert (paired.zone_lat_deg, paired.marker_distance_m) == (6.6546686, 150.0)
    # the paired geometry is checked against the receiver's position like a signed one
    with pytest.raises(errors.ZoneTooFarError):
        v.verify(p.encode_compact(make_beacon(seq=102, time_ms=T0_MS + 200)), T0_MS + 200, ABUJA)
    # 3 s after the geometry frame was heard it no longer holds
    late = make_beacon(seq=103, time_ms=T0_MS + 3100)
    assert not v.verify(p.encode_compact(late), T0_MS + 3100).has_geometry
    assert v.geometry(7, T0_MS + 3100) is None
    # another RSU's beacons never get it
    other = make_beacon(rsu_id=8, time_ms=T0_MS + 10)
    assert v.process(geometry, T0_MS + 10)
    assert not v.verify(p.encode_compact(other), T0_MS + 10).has_geometry


def test_a_geometry_frame_is_checked_for_freshness_and_needs_compact_allowed(
    root_key: p.PrivateKey, signer: p.Signer
) -> None:
    g = p.GeometryFrame.of(surveyed()).to_bytes()
    strict = p.Verifier([root_key.public_key()])
    with pytest.raises(errors.UnsignedFrameError):
        strict.process(g, T0_MS)
    lax = p.Verifier([root_key.public_key()], allow_compact=True)
    with pytest.raises(errors.StaleFrameError):
        lax.process(g, T0_MS + 2001)
    with pytest.raises(errors.FutureFrameError):
        lax.process(g, T0_MS - 41)
    assert lax.geometry(7, T0_MS) is None


def test_a_geometry_frame_never_changes_a_signed_beacon(
    root_key: p.PrivateKey, signer: p.Signer
) -> None:
    v = p.Verifier([root_key.public_key()], allow_compact=True)
    v.add_certificate(signer.certificate, T0_MS)
    forged = p.GeometryFrame(7, T0_MS % 65536, 9.0765, 7.3986, 9.0765, 7.3986, 10.0)
    v.process(forged.to_bytes(), T0_MS)
    got = v.verify(p.encode_beacon(surveyed(), signer), T0_MS)
    assert (got.zone_lat_deg, got.marker_distance_m) == (6.6546686, 150.0)
    unsurveyed = v.verify(p.encode_beacon(make_beacon(seq=101), signer), T0_MS)
    assert not unsurveyed.has_geometry


def test_a_marker_frame_counts_only_while_a_fresh_beacon_announces_it(
    root_key: p.PrivateKey, signer: p.Signer, verifier: p.Verifier
) -> None:
    marker = p.MarkerFrame(7, 150.0, 1).to_bytes()
    with pytest.raises(errors.UnannouncedMarkerError, match="no fresh beacon"):
        verifier.process(marker, T0_MS)
    verifier.verify(p.encode_beacon(surveyed(), signer), T0_MS)
    assert verifier.process(marker, T0_MS + 2000) == p.MarkerFrame(7, 150.0, 1)
    with pytest.raises(errors.UnannouncedMarkerError, match="announce a marker 150 m"):
        verifier.process(p.MarkerFrame(7, 90.0, 2).to_bytes(), T0_MS + 10)
    with pytest.raises(errors.UnannouncedMarkerError):
        verifier.process(p.MarkerFrame(8, 150.0, 3).to_bytes(), T0_MS + 10)
    with pytest.raises(errors.UnannouncedMarkerError):  # the announcement is 2 s old
        verifier.process(marker, T0_MS + 2001)
    # a marker group's lead announces the zone MARKER_LEAD_M further; nothing else does
    lead = p.MarkerFrame(7, 150.0 + p.MARKER_LEAD_M, 4)
    assert verifier.process(lead.to_bytes(), T0_MS + 10) == lead
    assert verifier.is_lead(lead)
    assert not verifier.is_lead(p.MarkerFrame(7, 150.0, 5))
    with pytest.raises(errors.UnannouncedMarkerError):
        verifier.process(p.MarkerFrame(7, 150.0 + 2 * p.MARKER_LEAD_M, 6).to_bytes(), T0_MS + 10)
    # a beacon without a marker withdraws the announcement
    later = make_beacon(seq=101, time_ms=T0_MS + 100)
    verifier.verify(p.encode_beacon(later, signer), T0_MS + 100)
    with pytest.raises(errors.UnannouncedMarkerError):
        verifier.process(marker, T0_MS + 110)


def test_a_forged_compact_beacon_cannot_move_a_signed_rsus_marker(
    root_key: p.PrivateKey, signer: p.Signer
) -> None:
    v = p.Verifier([root_key.public_key()], allow_compact=True)
    v.add_certificate(signer.certificate, T0_MS)
    v.verify(p.encode_beacon(surveyed(), signer), T0_MS)
    # a forged compact beacon and geometry frame announcing a marker at 10 m
    v.process(p.GeometryFrame(7, T0_MS % 65536, marker_distance_m=10.0).to_bytes(), T0_MS)
    v.verify(p.encode_compact(make_beacon(seq=5)), T0_MS)
    with pytest.raises(errors.UnannouncedMarkerError, match="150 m"):
        v.process(p.MarkerFrame(7, 10.0, 1).to_bytes(), T0_MS + 10)
    assert v.process(p.MarkerFrame(7, 150.0, 2).to_bytes(), T0_MS + 10)


def test_certificates_name_no_issuer_yet_revocations_still_apply(
    root_key: p.PrivateKey, signer: p.Signer, verifier: p.Verifier
) -> None:
    """The issuer the certificate no longer names is the root whose signature verified:
    its revocation list's currency still governs the certificate's beacons."""
    assert verifier.certificate_issuer(signer.digest) == p.key_id(root_key)
    rev = p.issue_revocation(root_key, (), this_update_ms=T0_MS - 10, next_update_ms=T0_MS - 1)
    verifier.apply_revocation(rev)
    with pytest.raises(errors.RevocationOverdueError):
        verifier.verify(p.encode_beacon(surveyed(), signer), T0_MS)
