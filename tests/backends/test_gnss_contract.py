"""One contract every GNSS backend passes (as test_radio_contract.py does for radios).

Each backend is fed the same receiver epochs its own way: the ``replay``
source as :class:`GnssFix` objects, the ``nmea`` backend as NMEA sentences
written to a pyserial ``loop://`` port, the ``gpsd`` backend as gpsd's JSON
reports from a scripted gpsd on loopback (the real gpsd, started by gpsfake,
is in test_gnss.py). The contract: what ``read`` gives back, the usability
rules, and the life cycle.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterator
from datetime import UTC, datetime
from typing import Any

import pytest

from rfbump.backends.gnss import UERE_M, GnssFix, GnssSource, ReplaySource, open_gnss
from rfbump.backends.nmea_out import DriveSample, drive_to_nmea
from rfbump.errors import GnssError

T0 = 1_766_577_600.0  # 2025-12-24 12:00:00 UTC
Z2_95 = math.sqrt(-2.0 * math.log(0.05))  # gpsd's eph: the 95 % circle


def sample(
    i: int = 0,
    *,
    hdop: float = 0.8,
    valid: bool = True,
    speed_mps: float = 13.9,
    course_deg: float = 84.4,
) -> DriveSample:
    """Epoch ``i`` of a straight drive north-east of Munich, one a second."""
    return DriveSample(
        T0 + i, 48.1173 + 1e-4 * i, 11.5166667 + 1e-4 * i, course_deg, speed_mps, hdop, valid
    )


class Feeder:
    """A backend under test and how to make its receiver report epochs."""

    def __init__(self, source: GnssSource, feed: Callable[[list[DriveSample]], None]) -> None:
        self.source = source
        self.feed = feed


def _gpsd_lines(s: DriveSample) -> list[str]:
    """What gpsd says of one epoch: SKY (the HDOP), then TPV (eph at 95 %)."""
    when = datetime.fromtimestamp(s.time_s, UTC).isoformat(timespec="milliseconds")
    sky = {"class": "SKY", "device": "/dev/ttyFAKE", "hdop": s.hdop}
    tpv: dict[str, Any] = {"class": "TPV", "device": "/dev/ttyFAKE", "time": when[:-6] + "Z"}
    if s.valid:
        tpv.update(mode=3, lat=s.lat_deg, lon=s.lon_deg, track=s.course_deg, speed=s.speed_mps)
        tpv["eph"] = s.hdop * UERE_M * Z2_95
    else:
        tpv["mode"] = 1
    return [json.dumps(sky), json.dumps(tpv)]


@pytest.fixture(params=["replay", "nmea-loop", "gpsd-fake"])
def feeder(
    request: pytest.FixtureRequest, fake_gpsd: Any, wait: Callable[..., bool]
) -> Iterator[Feeder]:
    if request.param == "replay":
        src = ReplaySource().open()
        assert isinstance(src, ReplaySource)

        def feed(samples: list[DriveSample]) -> None:
            for s in samples:
                mode = 3 if s.valid else 0
                lat, lon = (s.lat_deg, s.lon_deg) if s.valid else (math.nan, math.nan)
                src.push(
                    GnssFix(s.time_s, lat, lon, s.hdop * UERE_M, s.course_deg, s.speed_mps,
                            s.valid, s.hdop, mode, "replay", received_s=src.clock())
                )  # fmt: skip

        yield Feeder(src, feed)
        src.close()
        return
    if request.param == "nmea-loop":
        pytest.importorskip("pynmea2", reason="the gnss extra (pynmea2) is not installed")
        src = open_gnss("nmea", port="loop://")

        def feed(samples: list[DriveSample]) -> None:
            lines = drive_to_nmea(samples)
            target = src.counters()["lines"] + len(lines)
            src.send("".join(line + "\r\n" for line in lines).encode("ascii"))
            assert wait(lambda: src.counters()["lines"] >= target)

        yield Feeder(src, feed)
        src.close()
        return
    src = open_gnss("gpsd", port=fake_gpsd.port)
    fake_gpsd.client()

    def feed(samples: list[DriveSample]) -> None:
        lines = [line for s in samples for line in _gpsd_lines(s)]
        target = src.counters()["lines"] + len(lines)
        fake_gpsd.send("".join(line + "\n" for line in lines).encode())
        assert wait(lambda: src.counters()["lines"] >= target)

    yield Feeder(src, feed)
    src.close()


class TestGnssContract:
    def test_nothing_heard_yet_is_none(self, feeder: Feeder) -> None:
        assert feeder.source.read() is None

    def test_a_good_epoch_comes_back_as_stated(self, feeder: Feeder) -> None:
        s = sample(3)
        feeder.feed([sample(2), s])
        fix = feeder.source.read()
        assert fix is not None
        assert fix.valid, fix.reason
        assert fix.reason == ""
        assert fix.time_s == pytest.approx(s.time_s, abs=0.01)
        assert fix.lat_deg == pytest.approx(s.lat_deg, abs=1e-7)
        assert fix.lon_deg == pytest.approx(s.lon_deg, abs=1e-7)
        assert fix.sigma_m == pytest.approx(0.8 * UERE_M, rel=1e-3)
        assert fix.hdop == pytest.approx(0.8)
        assert fix.course_deg == pytest.approx(84.4, abs=0.01)
        assert fix.speed_mps == pytest.approx(13.9, abs=1e-3)
        assert fix.mode == 3
        assert fix.source.startswith(feeder.source.name)
        assert fix.received_s <= feeder.source.clock()

    def test_no_fix_is_invalid_not_raised(self, feeder: Feeder) -> None:
        feeder.feed([sample(0), sample(1, valid=False)])
        fix = feeder.source.read()
        assert fix is not None
        assert not fix.valid
        assert fix.mode == 0
        assert "no fix" in fix.reason or "no valid fix" in fix.reason
        assert math.isnan(fix.lat_deg)

    def test_recovery_after_no_fix(self, feeder: Feeder) -> None:
        feeder.feed([sample(0, valid=False)])
        bad = feeder.source.read()
        assert bad is not None
        assert not bad.valid
        feeder.feed([sample(1)])
        good = feeder.source.read()
        assert good is not None
        assert good.valid, good.reason

    def test_stale_fix_is_invalid_and_fresh_again_at_its_time(self, feeder: Feeder) -> None:
        feeder.feed([sample(0)])
        now = feeder.source.clock()
        stale = feeder.source.read(now + 2.5)
        assert stale is not None
        assert not stale.valid
        assert "stale" in stale.reason
        fresh = feeder.source.read(now)
        assert fresh is not None
        assert fresh.valid

    def test_high_hdop_is_invalid(self, feeder: Feeder) -> None:
        feeder.feed([sample(0, hdop=6.0)])
        fix = feeder.source.read()
        assert fix is not None
        assert not fix.valid
        assert "HDOP 6.0 > 5" in fix.reason

    def test_course_blanked_when_too_slow(self, feeder: Feeder) -> None:
        feeder.feed([sample(0, speed_mps=0.5)])
        fix = feeder.source.read()
        assert fix is not None
        assert fix.valid
        assert math.isnan(fix.course_deg)
        assert fix.speed_mps == pytest.approx(0.5, abs=1e-3)

    def test_counters_are_counts(self, feeder: Feeder) -> None:
        feeder.feed([sample(0), sample(1)])
        assert feeder.source.read() is not None  # a replay takes fixes in as they fall due
        counts = feeder.source.counters()
        assert all(isinstance(v, int) and v >= 0 for v in counts.values())
        assert counts["fixes"] >= 2

    def test_closed_source_refuses(self, feeder: Feeder) -> None:
        feeder.source.close()
        feeder.source.close()  # idempotent
        assert feeder.source.closed
        with pytest.raises(GnssError, match="closed"):
            feeder.source.read()
        with pytest.raises(GnssError, match="open after close"):
            feeder.source.open()
