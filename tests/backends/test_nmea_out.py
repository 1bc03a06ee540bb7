"""NMEA from a drive: checksums, formats, and the round trip through pynmea2 and the decoder.

The round trip through a real gpsd (gpsfake) is in test_gnss_gpsd.py.
"""

from __future__ import annotations

import math

import pytest

from rfbump.backends.nmea_out import (
    KNOT_MPS,
    MAX_SENTENCE_CHARS,
    DriveSample,
    drive_to_nmea,
    nmea_checksum,
    nmea_log,
    nmea_sentence,
)
from rfbump.errors import ParameterError

pynmea2 = pytest.importorskip("pynmea2", reason="the gnss extra (pynmea2) is not installed")

T0 = 1_766_577_600.0  # 2025-12-24 12:00:00 UTC


def test_checksum_of_the_published_examples() -> None:
    # DePriest's GGA and VTG examples (tests/backends/data/gnss/real_nmea.txt) end *47 and *48.
    assert nmea_checksum("GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,") == "47"
    assert nmea_sentence("GPVTG,054.7,T,034.4,M,005.5,N,010.2,K") == (
        "$GPVTG,054.7,T,034.4,M,005.5,N,010.2,K*48"
    )
    assert nmea_checksum("") == "00"


def test_an_epoch_in_the_receivers_order() -> None:
    lines = drive_to_nmea([(T0 + 0.2, 48.1173, 11.5166667, 84.4, 13.9, 0.9, True)])
    assert [line[3:6] for line in lines] == ["GGA", "GSA", "RMC", "VTG"]
    assert lines[0] == "$GPGGA,120000.20,4807.038000,N,01131.000002,E,1,08,0.90,0.0,M,0.0,M,,*6C"
    assert lines[2].startswith("$GPRMC,120000.20,A,4807.038000,N,01131.000002,E,27.019,84.40,")
    assert ",241225,,,A*" in lines[2]
    assert lines[3].startswith("$GPVTG,84.40,T,,M,27.019,N,50.040,K,A*")


def test_round_trip_through_pynmea2_and_the_decoder() -> None:
    from rfbump.backends.gnss_nmea import NmeaDecoder

    samples = [
        DriveSample(
            T0 + 0.1 * i, -33.8688 + 1e-5 * i, 151.2093 - 2e-5 * i, 359.99, 8.333, 1.2, True
        )
        for i in range(5)
    ] + [DriveSample(T0 + 0.5, 0.0, 0.0, math.nan, math.nan, math.nan, False)]
    lines = drive_to_nmea(samples, talker="GN", altitude_m=12.5, satellites=11)
    assert all(len(line) + 2 <= MAX_SENTENCE_CHARS for line in lines)
    for line in lines:
        pynmea2.parse(line, check=True)  # the checksum and the framing
    gga = pynmea2.parse(lines[0])
    assert gga.latitude == pytest.approx(-33.8688, abs=1e-8)
    assert gga.longitude == pytest.approx(151.2093, abs=1e-8)
    assert (gga.gps_qual, gga.num_sats, gga.altitude) == (1, "11", 12.5)

    dec = NmeaDecoder()
    fixes = dec.feed(nmea_log(samples).encode("ascii"), now_s=5.0)
    last_good = [f for f in fixes if f.valid][-1]
    s = samples[4]
    assert last_good.time_s == pytest.approx(s.time_s, abs=1e-6)
    assert last_good.lat_deg == pytest.approx(s.lat_deg, abs=1e-8)
    assert last_good.lon_deg == pytest.approx(s.lon_deg, abs=1e-8)
    assert last_good.course_deg == pytest.approx(359.99)
    assert last_good.speed_mps == pytest.approx(8.333, abs=1e-3)
    assert last_good.hdop == pytest.approx(1.2)
    assert last_good.mode == 3
    assert not fixes[-1].valid
    assert math.isnan(fixes[-1].lat_deg)
    assert dec.counters()["sentences"] == len(lines)


def test_rounding_carries_into_the_next_minute_and_degree() -> None:
    # 59.9999999' rounds to 60.000000': the degree carries; 12:00:59.999 rounds to 12:01:00.00
    lat = 10.0 + 59.99999999 / 60.0
    (gga, *_) = drive_to_nmea([(T0 + 59.999, lat, -0.0000000001, 0.0, 0.0, 1.0, True)])
    assert ",120100.00,1100.000000,N,00000.000000,E," in gga
    assert pynmea2.parse(gga).latitude == pytest.approx(11.0)


def test_no_fix_epoch_has_empty_fields_and_no_gsa_without_hdop() -> None:
    lines = drive_to_nmea([(T0, 0.0, 0.0, 10.0, 3.0, math.nan, False)])
    assert lines == [
        nmea_sentence("GPGGA,120000.00,,,,,0,00,,,,,,,"),
        nmea_sentence("GPRMC,120000.00,V,,,,,,,241225,,,N"),
        nmea_sentence("GPVTG,,T,,M,,N,,K,N"),
    ]


def test_unknown_course_and_speed_are_empty_fields() -> None:
    _, _, rmc, vtg = drive_to_nmea([(T0, 1.0, 1.0, math.nan, math.nan, 2.0, True)])
    assert ",A,0100.000000,N,00100.000000,E,,,241225," in rmc
    assert vtg == nmea_sentence("GPVTG,,T,,M,,N,,K,A")
    assert math.isclose(KNOT_MPS, 0.514444, rel_tol=1e-5)


@pytest.mark.parametrize(
    ("sample", "field"),
    [
        ((math.nan, 0.0, 0.0, 0.0, 0.0, 1.0, True), "samples[0].time_s"),
        ((-1.0, 0.0, 0.0, 0.0, 0.0, 1.0, True), "samples[0].time_s"),
        ((T0, 91.0, 0.0, 0.0, 0.0, 1.0, True), "samples[0].lat_deg"),
        ((T0, 0.0, math.nan, 0.0, 0.0, 1.0, True), "samples[0].lon_deg"),
        ((T0, 0.0, 0.0, math.inf, 0.0, 1.0, True), "samples[0].course_deg"),
        ((T0, 0.0, 0.0, 0.0, -1.0, 1.0, True), "samples[0].speed_mps"),
        ((T0, 0.0, 0.0, 0.0, 0.0, 120.0, True), "samples[0].hdop"),
        ((T0, 0.0, 0.0), "samples[0]"),
        ((T0, "north", 0.0, 0.0, 0.0, 1.0, True), "samples[0]"),
    ],
)
def test_bad_samples_are_named(sample: tuple[object, ...], field: str) -> None:
    with pytest.raises(ParameterError, match=rf"^{field.replace('[', '.').replace(']', '.')}"):
        drive_to_nmea([sample])  # type: ignore[list-item]


def test_bad_options_are_named() -> None:
    for kwargs, name in (
        ({"talker": "gp"}, "talker"),
        ({"talker": "GPS"}, "talker"),
        ({"satellites": 3}, "satellites"),
        ({"altitude_m": math.nan}, "altitude_m"),
    ):
        with pytest.raises(ParameterError, match=name):
            drive_to_nmea([], **kwargs)  # type: ignore[arg-type]


def test_log_text_is_crlf_lines() -> None:
    text = nmea_log([(T0, 1.0, 2.0, 3.0, 4.0, 1.0, True)])
    assert text.count("\r\n") == 4
    assert text.endswith("\r\n")
    assert text.isascii()
