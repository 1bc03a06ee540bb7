"""The nmea backend: real sentences, damaged ones, and a receiver on pyserial's loop://.

The real sentences are in data/gnss/real_nmea.txt, each group credited to
where it was published.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from datetime import UTC, datetime

import numpy as np
import pytest

from rfbump.backends.gnss import UERE_M, GnssFix, GnssRules, apply_rules, open_gnss
from rfbump.backends.nmea_out import KNOT_MPS, drive_to_nmea, nmea_sentence
from rfbump.errors import GnssError, ParameterError

pytest.importorskip("pynmea2", reason="the gnss extra (pynmea2) is not installed")
pytest.importorskip("serial", reason="the gnss extra (pyserial) is not installed")

from rfbump.backends.gnss_nmea import LINE_OUTCOMES, NmeaDecoder

NOW = 500.0
GGA = "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47"


def utc(*args: int) -> float:
    return datetime(*args, tzinfo=UTC).timestamp()  # type: ignore[misc]


def feed(dec: NmeaDecoder, lines: list[str], now_s: float = NOW) -> list[GnssFix]:
    return dec.feed("".join(line + "\r\n" for line in lines).encode("latin-1"), now_s)


def assert_partition(dec: NmeaDecoder) -> None:
    """Every line fell into exactly one category."""
    c = dec.counters()
    assert sum(c[k] for k in LINE_OUTCOMES) == c["lines"], c


# --- real sentences ---------------------------------------------------------------------


def test_depriest_gga_rmc_vtg(real_nmea: dict[str, list[str]]) -> None:
    dec = NmeaDecoder("nmea:test")
    gga, rmc, vtg = feed(dec, real_nmea["depriest"])
    # GGA: position, quality 1, 8 satellites, HDOP 0.9, an altitude (3-D); no date yet
    assert gga.lat_deg == pytest.approx(48 + 7.038 / 60)
    assert gga.lon_deg == pytest.approx(11 + 31.0 / 60)
    assert (gga.valid, gga.mode, gga.hdop) == (True, 3, 0.9)
    assert gga.sigma_m == pytest.approx(0.9 * UERE_M)
    assert gga.time_s == NOW  # no date known: the local clock
    assert math.isnan(gga.course_deg)
    assert gga.source == "nmea:test"
    # RMC of the same epoch: date 23 March 1994, 22.4 knots, course 84.4
    assert rmc.time_s == utc(1994, 3, 23, 12, 35, 19)
    assert rmc.speed_mps == pytest.approx(22.4 * 1852 / 3600)
    assert rmc.course_deg == pytest.approx(84.4)
    assert rmc.hdop == 0.9  # carried from the GGA
    # VTG: course 54.7 true, 10.2 km/h (the km/h field is preferred to the knots)
    assert vtg.course_deg == pytest.approx(54.7)
    assert vtg.speed_mps == pytest.approx(10.2 / 3.6)
    assert vtg.time_s == rmc.time_s
    assert apply_rules(vtg, NOW, GnssRules()).valid
    assert dec.counters()["sentences"] == 3
    assert_partition(dec)


def test_pynmea2_readme_gga_south_east(real_nmea: dict[str, list[str]]) -> None:
    (f,) = feed(NmeaDecoder(), real_nmea["pynmea2"])
    assert f.lat_deg == pytest.approx(-(19 + 29.045 / 60))
    assert f.lon_deg == pytest.approx(24 + 10.506 / 60)
    assert f.valid
    assert f.hdop == 2.6
    # HDOP 2.6 states 13 m: over the 10 m limit, so not usable
    used = apply_rules(f, NOW, GnssRules())
    assert not used.valid
    assert used.reason == "sigma 13.0 m > 10 m"


def test_ublox6_epoch(real_nmea: dict[str, list[str]]) -> None:
    *_, f = feed(NmeaDecoder(), real_nmea["ublox6"])
    assert f.time_s == utc(2011, 5, 28, 9, 27, 50)
    assert f.lat_deg == pytest.approx(53 + 21.6802 / 60)
    assert f.lon_deg == pytest.approx(-(6 + 30.3372 / 60))
    assert (f.valid, f.mode, f.hdop) == (True, 3, 1.03)
    assert f.course_deg == pytest.approx(31.66)
    assert f.speed_mps == pytest.approx(0.02 * KNOT_MPS)
    used = apply_rules(f, NOW, GnssRules())
    assert used.valid
    assert math.isnan(used.course_deg)  # 0.01 m/s: no course


def test_gpsd_doc_rmc_with_empty_course(real_nmea: dict[str, list[str]]) -> None:
    (f,) = feed(NmeaDecoder(), real_nmea["gpsd_doc"])
    assert f.time_s == utc(2017, 1, 10, 0, 10, 31)
    assert f.lat_deg == pytest.approx(44 + 4.13993 / 60)
    assert f.lon_deg == pytest.approx(-(121 + 18.86023 / 60))
    assert f.valid
    assert f.mode == 2  # RMC alone: at least 2-D
    assert math.isnan(f.course_deg)
    assert math.isnan(f.hdop)
    assert math.isnan(f.sigma_m)  # nothing stated its accuracy ...
    assert apply_rules(f, NOW, GnssRules()).reason == "no stated accuracy"  # ... so unusable


def test_noaa_dgps_second_with_long_lines_and_unused_sentences(
    real_nmea: dict[str, list[str]],
) -> None:
    dec = NmeaDecoder()
    fixes = feed(dec, real_nmea["noaa_dgps"])
    f = fixes[-1]
    assert f.time_s == utc(2020, 2, 10, 17, 0, 0)
    assert f.lat_deg == pytest.approx(14 + 20.39092235 / 60, abs=1e-12)
    assert f.lon_deg == pytest.approx(-(55 + 15.55719793 / 60), abs=1e-12)
    assert (f.valid, f.mode, f.hdop) == (True, 3, 2.2)  # GGA quality 2 (DGPS); GSA fix type 3
    assert f.course_deg == pytest.approx(218.96)
    assert f.speed_mps == pytest.approx(0.39 * KNOT_MPS)
    c = dec.counters()
    assert c["sentences"] == 4  # GSA, GGA, VTG, RMC
    assert c["ignored"] == 5  # GSV, GST, HDT, GLL, ZDA
    assert c["too_long"] == 0  # the 84-character GGA fits the default 128
    assert_partition(dec)


def test_receiver_without_fix(real_nmea: dict[str, list[str]]) -> None:
    dec = NmeaDecoder()
    fixes = feed(dec, real_nmea["no_fix"])
    assert len(fixes) == 4
    for f in fixes:
        assert not f.valid
        assert f.mode == 0
    gga = fixes[0]
    assert gga.reason == "GGA quality 0 (no fix)"
    assert gga.lat_deg == pytest.approx(56 + 11.5305 / 60)  # the receiver's stale position
    assert fixes[-1].reason == "GGA quality 0 (no fix); RMC status V (void)"
    used = apply_rules(fixes[-1], NOW, GnssRules())
    assert not used.valid
    assert used.reason.startswith("GGA quality 0 (no fix); RMC status V (void); no fix (mode 0)")


def test_cold_start_all_fields_empty(real_nmea: dict[str, list[str]]) -> None:
    dec = NmeaDecoder()
    rmc, gga = feed(dec, real_nmea["cold_start"])
    for f in (rmc, gga):
        assert not f.valid
        assert math.isnan(f.lat_deg)
        assert math.isnan(f.lon_deg)
        assert f.time_s == NOW  # no time at all: the local clock
    assert gga.hdop == 99.99
    assert_partition(dec)


def test_gga_quality_values() -> None:
    dec = NmeaDecoder()
    for quality, valid in (("2", True), ("4", True), ("5", True), ("6", False), ("8", False)):
        body = f"GPGGA,123519,4807.038,N,01131.000,E,{quality},08,0.9,545.4,M,46.9,M,,"
        (f,) = feed(dec, [nmea_sentence(body)])
        assert f.valid is valid, quality
    assert "dead reckoning" in feed(dec, [nmea_sentence(body.replace(",8,", ",6,"))])[0].reason


def test_rmc_mode_indicator_n_and_e_are_no_fix() -> None:
    dec = NmeaDecoder()
    for mode, valid in (("A", True), ("D", True), ("E", False), ("N", False)):
        body = f"GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W,{mode}"
        (f,) = feed(dec, [nmea_sentence(body)])
        assert f.valid is valid, mode


# --- epochs -------------------------------------------------------------------------------


def test_rmc_first_then_gga_is_one_epoch_and_hdop_carries_over() -> None:
    t0 = utc(2025, 12, 24, 12, 0, 0)
    dec = NmeaDecoder()
    first = drive_to_nmea([(t0, 48.0, 11.0, 90.0, 10.0, 1.5, True)])
    feed(dec, first)
    gga, _gsa, rmc, _vtg = drive_to_nmea([(t0 + 1, 48.001, 11.0, 80.0, 12.0, 0.7, True)])
    (r,) = feed(dec, [rmc], NOW + 1)  # a receiver that sends RMC first
    assert r.hdop == 1.5  # the last epoch's, until this epoch's GGA
    assert r.time_s == t0 + 1
    (g,) = feed(dec, [gga], NOW + 1)
    assert g.hdop == 0.7
    assert g.course_deg == 80.0  # the RMC's course stays with its epoch
    assert g.received_s == NOW + 1
    # a new epoch forgets the last one's course and speed
    (g2,) = feed(dec, [drive_to_nmea([(t0 + 2, 48.002, 11.0, 70.0, 12.0, 0.7, True)])[0]])
    assert math.isnan(g2.course_deg)
    # ... and the HDOP is not carried for ever (CARRY_S)
    late_rmc = drive_to_nmea([(t0 + 99, 48.003, 11.0, 70.0, 12.0, 0.7, True)])[2]
    (late,) = feed(dec, [late_rmc], NOW + 100)
    assert math.isnan(late.hdop)


def test_a_bad_sentence_leaves_the_epoch_as_it_was() -> None:
    dec = NmeaDecoder()
    (good,) = feed(dec, [GGA])
    # an RMC of the next second with a latitude but no longitude is refused whole ...
    bad = nmea_sentence("GPRMC,123520,V,4807.038,N,,,022.4,084.4,230394,,")
    assert feed(dec, [bad]) == []
    assert dec.counters()["bad_values"] == 1
    # ... so the VTG that follows still belongs to the good epoch
    (after,) = feed(dec, [nmea_sentence("GPVTG,054.7,T,,M,005.5,N,010.2,K,A")])
    assert after.valid
    assert (after.lat_deg, after.lon_deg) == (good.lat_deg, good.lon_deg)
    assert after.course_deg == pytest.approx(54.7)


def test_gga_after_midnight_takes_the_next_day() -> None:
    dec = NmeaDecoder()
    before = utc(2025, 12, 31, 23, 59, 59)
    feed(dec, drive_to_nmea([(before, 1.0, 1.0, 0.0, 5.0, 1.0, True)]))
    (gga, *_rest) = drive_to_nmea([(before + 2, 1.0, 1.0, 0.0, 5.0, 1.0, True)])
    (f,) = feed(dec, [gga])  # the GGA of 00:00:01 comes before the RMC that dates it
    assert f.time_s == utc(2026, 1, 1, 0, 0, 1)


# --- damaged input: counted and skipped, never raised --------------------------------------


def test_bad_checksum_is_counted_and_the_last_fix_stands() -> None:
    dec = NmeaDecoder()
    (good,) = feed(dec, [GGA])
    assert good.valid
    damaged = [GGA.replace("4807.038", "4807.039"), GGA[:-2] + "00", GGA[:-2] + "4G"]
    assert feed(dec, damaged) == []
    c = dec.counters()
    assert c["bad_checksum"] == 2
    assert c["malformed"] == 1  # *4G is no checksum field at all
    assert_partition(dec)


def test_truncated_lines_never_raise() -> None:
    dec = NmeaDecoder()
    for cut in range(1, len(GGA)):
        assert dec.feed_line(GGA[:cut].encode(), NOW) is None, cut
    c = dec.counters()
    assert c["no_checksum"] + c["malformed"] == len(GGA) - 1
    assert c["sentences"] == 0
    assert_partition(dec)


def test_a_line_cut_across_reads_is_held_until_its_end() -> None:
    dec = NmeaDecoder()
    data = (GGA + "\r\n").encode()
    assert dec.feed(data[:30], NOW) == []
    (f,) = dec.feed(data[30:], NOW)
    assert f.valid


def test_without_checksum_when_allowed() -> None:
    dec = NmeaDecoder(require_checksum=False)
    (f,) = feed(dec, [GGA[:-3]])
    assert f.valid
    assert feed(dec, [GGA[:-2] + "00"]) == []  # a wrong checksum is still refused
    assert dec.counters()["bad_checksum"] == 1


def test_all_garbage_lines() -> None:
    dec = NmeaDecoder()
    junk = ["garbage###", ",,,,*", "$", "$*00", "$GP", "$GPGGA", "$$$$$$", "*47", "$GPXYZ,1,2*5B"]
    assert feed(dec, junk) == []
    assert dec.counters()["sentences"] == 0
    assert_partition(dec)


def test_random_bytes_never_raise_and_a_good_line_still_gets_through() -> None:
    rng = np.random.default_rng(20251224)
    dec = NmeaDecoder()
    for _ in range(20):
        dec.feed(rng.integers(0, 256, size=512, dtype=np.uint8).tobytes(), NOW)
    (f,) = dec.feed(b"\r\n" + GGA.encode() + b"\r\n", NOW)
    assert f.valid
    assert_partition(dec)


def test_line_noise_before_the_dollar_is_skipped() -> None:
    dec = NmeaDecoder()
    (f,) = dec.feed(b"\x13\x37\xff#" + GGA.encode() + b"\r\n", NOW)
    assert f.valid
    assert dec.counters()["garbage_bytes"] == 4
    # a sentence cut by a replug, the next one on the same line
    (f,) = dec.feed(b"$GPRMC,1235" + GGA.encode() + b"\n", NOW)
    assert f.valid


def test_non_ascii_is_counted() -> None:
    dec = NmeaDecoder()
    lines = ["$GPGGA,123519,4807.038,N,01131.000,É,1,08,0.9,545.4,M,46.9,M,,*47", GGA]
    (f,) = feed(dec, lines)
    assert f.valid
    assert dec.feed(b"$GPGGA,1\x00\x01,*00\n", NOW) == []
    assert dec.counters()["non_ascii"] == 2
    assert_partition(dec)


def test_over_long_lines_are_dropped_whole() -> None:
    dec = NmeaDecoder(max_line_bytes=128)
    assert dec.feed(b"$GPGGA," + b"9" * 5000, NOW) == []  # a stream with no line end
    (f,) = dec.feed(b"9999\r\n" + GGA.encode() + b"\r\n", NOW)
    assert f.valid
    assert dec.counters()["too_long"] == 1
    assert_partition(dec)
    with pytest.raises(ParameterError, match=r"gnss\.max_line_bytes"):
        NmeaDecoder(max_line_bytes=4)


def test_empty_fields() -> None:
    dec = NmeaDecoder()
    (f,) = feed(dec, [nmea_sentence("GPGGA,123519,4807.038,N,01131.000,E,1,08,,545.4,M,46.9,M,,")])
    assert f.valid
    assert math.isnan(f.hdop)
    assert apply_rules(f, NOW, GnssRules()).reason == "no stated accuracy"
    (f,) = feed(dec, [nmea_sentence("GPRMC,123520,A,4807.038,N,01131.000,E,,,230394,,")])
    assert math.isnan(f.speed_mps)
    assert math.isnan(f.course_deg)
    (f,) = feed(dec, [nmea_sentence("GPVTG,,T,,M,,N,,K,A")])
    assert math.isnan(f.course_deg)
    # a GGA without its mandatory quality, an RMC without its status
    assert feed(dec, [nmea_sentence("GPGGA,123521,4807.038,N,01131.000,E,,08,0.9,,,,,,")]) == []
    assert feed(dec, [nmea_sentence("GPRMC,123521,,4807.038,N,01131.000,E,,,230394,,")]) == []
    assert dec.counters()["malformed"] == 2
    assert_partition(dec)


@pytest.mark.parametrize(
    "body",
    [
        "GPGGA,123519,nan,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,",
        "GPGGA,123519,4807.038,N,01131.000,E,1,08,nan,545.4,M,46.9,M,,",
        "GPGGA,123519,4807.038,N,01131.000,E,1,08,inf,545.4,M,46.9,M,,",
        "GPGGA,123519,4807.038,N,01131.000,E,1,08,1e999,545.4,M,46.9,M,,",
        "GPGGA,123519,4807.038,N,01131.000,E,1,08,-0.9,545.4,M,46.9,M,,",
        "GPGGA,123519,4867.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,",  # 67 minutes
        "GPGGA,123519,9107.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,",  # 91 degrees
        "GPGGA,123519,4807.038,X,01131.000,E,1,08,0.9,545.4,M,46.9,M,,",  # hemisphere X
        "GPGGA,123519,4807.038,N,,,1,08,0.9,545.4,M,46.9,M,,",  # latitude alone
        "GPGGA,253519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,",  # hour 25
        "GPGGA,123519,4807.038,N,01131.000,E,X,08,0.9,545.4,M,46.9,M,,",  # quality X
        "GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,1e400,M,46.9,M,,",
        "GPRMC,123519,A,4807.038,N,01131.000,E,99999999999999999999,084.4,230394,,",
        "GPRMC,123519,A,4807.038,N,01131.000,E,022.4,-84.4,230394,,",
        "GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,320394,,",  # 32 March
        "GPRMC,123519,Q,4807.038,N,01131.000,E,022.4,084.4,230394,,",  # status Q
        "GPVTG,nan,T,,M,005.5,N,010.2,K",
        "GPVTG,054.7,T,,M,005.5,N,1e308,K",
        "GPGSA,A,7,,,,,,,,,,,,,1.0,1.0,1.0",  # fix type 7
        "GPGSA,A,3,,,,,,,,,,,,,1.0,NaN,1.0",
    ],
)
def test_nan_huge_and_out_of_range_fields_are_bad_values(body: str) -> None:
    dec = NmeaDecoder()
    assert dec.feed_line(nmea_sentence(body).encode(), NOW) is None
    assert dec.counters()["bad_values"] == 1, dec.counters()


# --- the backend on a pyserial loop:// port ------------------------------------------------


def test_nmea_backend_on_loop_port(wait: Callable[..., bool]) -> None:
    t0 = utc(2025, 12, 24, 12, 0, 0)
    drive = [(t0 + i, 48.0 + 1e-4 * i, 11.0, 45.0, 15.0, 1.1, True) for i in range(20)]
    lines = drive_to_nmea(drive)
    noise = [b"$GP\xff\xfe\x00GGA*00\r\n", b"$GPGGA,123519,4807.03\r\n", b"x" * 4000 + b"\n"]
    with open_gnss("nmea", port="loop://", baudrate=115200, history=200) as src:
        assert src.read() is None
        for i, line in enumerate(lines):  # 80 sentences, noise after the 4th, 24th, 44th, 64th
            src.send(line.encode() + b"\r\n")  # type: ignore[attr-defined]
            if i % 20 == 3:
                src.send(noise[(i // 20) % 3])  # type: ignore[attr-defined]
        src.send(noise[1] + noise[2])  # type: ignore[attr-defined]
        total = len(lines) + 6
        assert wait(lambda: src.counters()["lines"] >= total), src.counters()
        fix = src.read()
        assert fix is not None
        assert fix.valid, fix.reason
        assert fix.time_s == t0 + 19
        assert fix.lat_deg == pytest.approx(48.0019, abs=1e-9)
        assert fix.course_deg == pytest.approx(45.0)
        assert fix.speed_mps == pytest.approx(15.0, abs=1e-3)
        assert fix.source == "nmea:loop://"
        c = src.counters()
        assert c["sentences"] == len(lines)
        assert (c["non_ascii"], c["no_checksum"], c["too_long"]) == (2, 2, 2)
        assert c["lines"] == total
        history = src.history()  # type: ignore[attr-defined]
        # the first epoch's GGA and GSA come before any date: stamped with the local clock
        assert [f.time_s < 1e9 for f in history[:3]] == [True, True, False]
        assert sorted({f.time_s for f in history[2:]}) == [t0 + i for i in range(20)]
    assert src.closed


def test_nmea_backend_refuses_a_port_it_cannot_open() -> None:
    with pytest.raises(GnssError, match="cannot open /dev/ttyNOSUCH0"):
        open_gnss("nmea", port="/dev/ttyNOSUCH0")
    with pytest.raises(GnssError, match="cannot open nosuchscheme://"):
        open_gnss("nmea", port="nosuchscheme://x")
    for kwargs, name in (({"port": ""}, "gnss.port"), ({"baudrate": 0}, "gnss.baudrate")):
        with pytest.raises(ParameterError, match=name):
            open_gnss("nmea", **({"port": "loop://"} | kwargs))
    src = open_gnss("nmea", port="loop://")
    src.close()
    with pytest.raises(GnssError, match="not open"):
        src.send(b"x")  # type: ignore[attr-defined]
