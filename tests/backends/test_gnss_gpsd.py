"""The gpsd backend: gpsd's JSON reports, reconnects, and a real gpsd started by gpsfake.

Real reports are in data/gnss/real_gpsd.jsonl (sources credited there).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import socket
import subprocess
from collections.abc import Callable, Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pytest

from rfbump.backends.gnss import UERE_M, GnssRules, apply_rules, open_gnss
from rfbump.backends.gnss_gpsd import GpsdDecoder
from rfbump.backends.nmea_out import DriveSample, nmea_log
from rfbump.errors import GnssError, ParameterError
from rfbump.hil.gnss import gpsd_answers, port_outside_the_ephemeral_range, stop_process_group

NOW = 700.0
Z1 = 1.959963984540054  # the 97.5 % quantile of the standard normal
Z2 = math.sqrt(-2.0 * math.log(0.05))


def utc(*args: int) -> float:
    return datetime(*args, tzinfo=UTC).timestamp()  # type: ignore[misc]


def lines_of(reports: list[dict[str, Any]]) -> bytes:
    return "".join(json.dumps(r) + "\n" for r in reports).encode()


def test_real_receiver_tpv_and_sky(real_gpsd: dict[str, list[str]]) -> None:
    dec = GpsdDecoder()
    tpv, sky = (line.encode() for line in real_gpsd["receiver"])
    f = dec.feed_line(tpv, NOW)
    assert f is not None
    assert f.time_s == utc(2024, 8, 16, 18, 10, 53)
    assert (f.lat_deg, f.lon_deg) == (32.161865687, -109.541588222)
    assert f.sigma_m == pytest.approx(12.73 / Z2)  # eph, from gpsd's 95 % to one sigma
    assert f.speed_mps == 0.004
    assert math.isnan(f.course_deg)  # no track in this report
    assert math.isnan(f.hdop)  # no SKY yet
    assert (f.valid, f.mode, f.source, f.received_s) == (True, 3, "gpsd:/dev/ttyACM0", NOW)
    assert dec.feed_line(sky, NOW) is None
    again = dec.feed_line(tpv, NOW + 1)
    assert again is not None
    assert again.hdop == 0.67  # from the SKY
    assert dec.counters()["tpv"] == 2
    assert dec.counters()["sky"] == 1


def test_epx_epy_when_there_is_no_eph(real_gpsd: dict[str, list[str]]) -> None:
    report = json.loads(real_gpsd["receiver"][0])
    del report["eph"]
    f = GpsdDecoder().feed_line(json.dumps(report).encode(), NOW)
    assert f is not None
    assert f.sigma_m == pytest.approx(6.508 / Z1)  # the larger axis
    f = GpsdDecoder(confidence=0.6827).feed_line(json.dumps(report).encode(), NOW)
    assert f is not None
    assert f.sigma_m == pytest.approx(6.508, rel=1e-3)


def test_sky_hdop_when_gpsd_states_no_error() -> None:
    dec = GpsdDecoder()
    dec.feed(lines_of([{"class": "SKY", "hdop": 1.4}]), NOW)
    (f,) = dec.feed(lines_of([{"class": "TPV", "mode": 2, "lat": 1.0, "lon": 2.0}]), NOW + 1)
    assert f.sigma_m == pytest.approx(1.4 * UERE_M)
    assert f.mode == 2
    assert f.time_s == NOW + 1  # no time in the report: the local clock
    (late,) = dec.feed(lines_of([{"class": "TPV", "mode": 2, "lat": 1.0, "lon": 2.0}]), NOW + 60)
    assert math.isnan(late.hdop)  # a SKY this old no longer applies
    assert math.isnan(late.sigma_m)


def test_gpsd_322_output_captured_here(real_gpsd: dict[str, list[str]]) -> None:
    dec = GpsdDecoder()
    fixes = dec.feed("\n".join(real_gpsd["gpsd322"]).encode() + b"\n", NOW)
    assert len(fixes) == 3
    first, second, third = fixes
    assert math.isnan(first.lat_deg)  # mode 3 but no position yet
    assert not first.valid
    assert first.mode == 0
    assert second.time_s == utc(2034, 3, 28, 4, 36, 21)  # gpsd's rollover guard at work
    assert second.course_deg == 354.03
    assert second.sigma_m == pytest.approx(26.6 / Z2)  # HDOP 1.4 x gpsd's 19 m
    assert apply_rules(second, NOW, GnssRules()).reason == "sigma 10.9 m > 10 m"
    assert third.lat_deg == 37.86745
    assert dec.version == "3.22"
    c = dec.counters()
    assert (c["lines"], c["tpv"], c["ignored"]) == (7, 3, 4)


def test_no_fix_modes_and_statuses() -> None:
    dec = GpsdDecoder()
    (f,) = dec.feed(lines_of([{"class": "TPV", "mode": 1}]), NOW)
    assert (f.valid, f.mode) == (False, 0)
    assert "gpsd mode 1 (no fix)" in f.reason
    good = {"class": "TPV", "mode": 3, "lat": 1.0, "lon": 2.0, "eph": 5.0}
    for status, valid in ((1, True), (2, True), (5, False), (6, True), (7, False), (8, False)):
        (f,) = dec.feed(lines_of([{**good, "status": status}]), NOW)
        assert f.valid is valid, status


def test_partial_lines_across_reads() -> None:
    dec = GpsdDecoder()
    data = lines_of([{"class": "TPV", "mode": 3, "lat": 1.0, "lon": 2.0, "eph": 5.0}] * 2)
    out = []
    for i in range(0, len(data), 7):
        out += dec.feed(data[i : i + 7], NOW)
    assert len(out) == 2
    assert dec.counters()["bad_json"] == 0


@pytest.mark.parametrize(
    ("line", "counter"),
    [
        (b"not json", "bad_json"),
        (b'{"class": "TPV", "mode": 3', "bad_json"),  # truncated
        (b"[1, 2, 3]", "bad_json"),
        (b'{"mode": 3}', "bad_json"),  # no class
        (b"\xff\xfe{}", "bad_json"),
        (b"[" * 5000 + b"]" * 5000, "bad_json"),  # nested past the recursion limit
        (b'{"class":"TPV","mode":3,"lat":NaN,"lon":2.0}', "bad_values"),
        (b'{"class":"TPV","mode":3,"lat":1e999,"lon":2.0}', "bad_values"),
        (b'{"class":"TPV","mode":3,"lat":91,"lon":2.0}', "bad_values"),
        (b'{"class":"TPV","mode":3,"lat":"52.1","lon":2.0}', "bad_values"),
        (b'{"class":"TPV","mode":3,"lat":1,"lon":2,"eph":' + b"9" * 400 + b"}", "bad_values"),
        (b'{"class":"TPV","mode":"3"}', "bad_values"),
        (b'{"class":"TPV","mode":true}', "bad_values"),
        (b'{"class":"TPV","mode":7}', "bad_values"),
        (b'{"class":"TPV","mode":3,"time":"yesterday"}', "bad_values"),
        (b'{"class":"TPV","mode":3,"time":"2025-12-24T12:00:00"}', "bad_values"),  # no zone
        (b'{"class":"TPV","mode":3,"speed":-1}', "bad_values"),
        (b'{"class":"TPV","mode":3,"status":"DGPS"}', "bad_values"),
        (b'{"class":"SKY","hdop":-2}', "bad_values"),
        (b'{"class":"GST","rms":1.0}', "ignored"),
        (b'{"class":"ERROR","message":"Unrecognized request \'?FOO\'"}', "errors"),
    ],
)
def test_malformed_reports_are_counted_and_skipped(line: bytes, counter: str) -> None:
    dec = GpsdDecoder()
    assert dec.feed_line(line, NOW) is None
    assert dec.counters()[counter] == 1, dec.counters()
    assert dec.counters()["lines"] == 1


def test_error_message_is_kept() -> None:
    dec = GpsdDecoder()
    dec.feed(lines_of([{"class": "ERROR", "message": "Can't open /dev/ttyUSB9."}]), NOW)
    assert dec.last_error == "Can't open /dev/ttyUSB9."


def test_over_long_report_is_dropped() -> None:
    dec = GpsdDecoder(max_line_bytes=1024)
    assert dec.feed(b'{"class":"SKY","satellites":[' + b"{}," * 2000, NOW) == []
    (f,) = dec.feed(b"]}\n" + lines_of([{"class": "TPV", "mode": 2, "lat": 1, "lon": 2}]), NOW)
    assert f.lat_deg == 1.0
    assert dec.counters()["too_long"] == 1


def test_device_filter() -> None:
    dec = GpsdDecoder(device="/dev/ttyUSB0")
    reports = [
        {"class": "TPV", "device": "/dev/ttyUSB1", "mode": 3, "lat": 5.0, "lon": 5.0},
        {"class": "TPV", "device": "/dev/ttyUSB0", "mode": 3, "lat": 1.0, "lon": 2.0},
    ]
    (f,) = dec.feed(lines_of(reports), NOW)
    assert f.source == "gpsd:/dev/ttyUSB0"
    assert dec.counters()["other_device"] == 1


def test_bad_options_are_named() -> None:
    for kwargs, name in (
        ({"port": 0}, "gnss.port"),
        ({"port": True}, "gnss.port"),
        ({"host": ""}, "gnss.host"),
        ({"confidence": 1.0}, "gnss.confidence"),
        ({"device": "/dev/" + "x" * 80}, "gnss.device"),
        ({"reconnect_s": 0.0}, "gnss.reconnect_s"),
        ({"history": -1}, "gnss.history"),
        ({"connect_timeout_s": 0}, "gnss.connect_timeout_s"),
        ({"max_hdop": -1}, "gnss.max_hdop"),
    ):
        with pytest.raises(ParameterError, match=name):
            open_gnss("gpsd", **kwargs)


# --- the backend over TCP ---------------------------------------------------------------------


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def test_no_gpsd_listening_fails_loudly() -> None:
    with pytest.raises(GnssError, match=r"gpsd at 127\.0\.0\.1:\d+: cannot connect"):
        open_gnss("gpsd", port=_free_port())


def test_watch_request_and_reconnect(fake_gpsd: Any, wait: Callable[..., bool]) -> None:
    tpv = {"class": "TPV", "mode": 3, "lat": 1.0, "lon": 2.0, "eph": 5.0}
    with open_gnss("gpsd", port=fake_gpsd.port, device="/dev/ttyUSB0", reconnect_s=0.05) as src:
        fake_gpsd.client()
        assert fake_gpsd.requests[0] == (
            b'?WATCH={"enable":true,"json":true,"device":"/dev/ttyUSB0"}\n'
        )
        fake_gpsd.send(lines_of([{**tpv, "device": "/dev/ttyUSB0"}])[:-9])  # cut mid-line
        fake_gpsd.drop()  # gpsd restarts
        assert wait(lambda: src.counters()["disconnects"] == 1)
        fake_gpsd.client()
        assert wait(lambda: src.counters()["connects"] == 2)
        assert src.read() is None  # the half line before the drop was forgotten
        fake_gpsd.send(lines_of([{**tpv, "device": "/dev/ttyUSB0", "lat": 3.0}]))
        assert wait(lambda: src.counters()["tpv"] == 1)
        fix = src.read()
        assert fix is not None
        assert fix.lat_deg == 3.0
        assert fix.valid
        assert src.counters()["bad_json"] == 0
        assert len(fake_gpsd.requests) == 2


# --- a real gpsd, started by gpsfake ---------------------------------------------------------


def _stop(p: subprocess.Popen[bytes]) -> None:
    """End gpsfake and the gpsd it spawned (its own process group)."""
    stop_process_group(p)


@pytest.fixture
def gpsfake(
    tmp_path: Path, wait: Callable[..., bool]
) -> Iterator[Callable[[Path], tuple[int, subprocess.Popen[bytes]]]]:
    """Start ``gpsfake`` on a log and a free loopback port; stop it and its gpsd afterwards."""
    exe = shutil.which("gpsfake")
    if exe is None:
        pytest.skip("gpsfake is not installed (Debian gpsd-clients; scripts/system-deps.sh)")
    procs: list[subprocess.Popen[bytes]] = []
    errors = tmp_path / "gpsfake.err"

    def start(log: Path) -> tuple[int, subprocess.Popen[bytes]]:
        env = {**os.environ, "TMPDIR": str(tmp_path)}  # gpsfake's control socket goes here
        for _ in range(3):  # a port taken meanwhile makes gpsd exit: take another
            port = port_outside_the_ephemeral_range()
            # -n: gpsd reads the log at once; -c: 10 ms between sentences; no -1, so the
            # log plays in a loop and an epoch missed before the client watched comes again.
            cmd = [exe, "-q", "-n", "-c", "0.01", "-P", str(port), str(log)]
            with errors.open("ab") as err:
                p = subprocess.Popen(
                    cmd, stdout=subprocess.DEVNULL, stderr=err, env=env, start_new_session=True
                )
            procs.append(p)
            wait(lambda p=p, port=port: p.poll() is not None or gpsd_answers(port), 60.0)
            if p.poll() is None and gpsd_answers(port):
                return port, p
            _stop(p)
        raise AssertionError(f"gpsfake did not start gpsd: {errors.read_text()}")

    yield start
    for p in procs:
        _stop(p)


@pytest.mark.integration
def test_real_gpsd_fed_by_gpsfake(
    gpsfake: Callable[[Path], tuple[int, Any]], tmp_path: Path, wait: Callable[..., bool]
) -> None:
    # A drive of 12 s generated by nmea_out: dated today (gpsd 3.22 moves dates
    # before its build by 1024 weeks), turning from 90 to 145 degrees, HDOP 0.8
    # then 3.0 for the last three epochs.
    t0 = float(int(datetime.now(UTC).timestamp()) - 600)
    drive = [
        DriveSample(t0 + i, 52.0 + 1e-4 * i, 4.0 + 2e-4 * i, 90.0 + 5 * i, 12.5, hdop, True)
        for i in range(12)
        for hdop in [0.8 if i < 9 else 3.0]
    ]
    log = tmp_path / "drive.nmea"
    log.write_text(nmea_log(drive), encoding="ascii", newline="")
    port, proc = gpsfake(log)
    with open_gnss("gpsd", port=port, history=10_000) as src:

        def complete() -> dict[float, Any]:
            """The last fix gpsd gave of each epoch of the drive, once it has its track."""
            by_time = {f.time_s: f for f in src.history() if not math.isnan(f.course_deg)}  # type: ignore[attr-defined]
            return {s.time_s: by_time[s.time_s] for s in drive if s.time_s in by_time}

        done = wait(lambda: len(complete()) == len(drive) or proc.poll() is not None, 60.0)
        why = (src.counters(), sorted(complete()), (tmp_path / "gpsfake.err").read_text())
        assert proc.poll() is None, why  # gpsfake (and its gpsd) still running
        assert done, why
        got = complete()
        assert src.decoder.version  # type: ignore[attr-defined]
        assert src.counters()["bad_json"] == 0
    for s in drive:
        f = got[s.time_s]
        assert f.lat_deg == pytest.approx(s.lat_deg, abs=1e-8)
        assert f.lon_deg == pytest.approx(s.lon_deg, abs=1e-8)
        assert f.course_deg == pytest.approx(s.course_deg, abs=1e-3)
        assert f.speed_mps == pytest.approx(s.speed_mps, abs=1e-3)
        assert f.mode == 3
        assert f.source.startswith("gpsd:/dev/pts/")
        # gpsd's own model: eph = HDOP x 19 m at 95 %, i.e. sigma = HDOP x 7.76 m
        assert f.sigma_m == pytest.approx(s.hdop * 19.0 / Z2, rel=1e-3)
        used = apply_rules(f, f.received_s, GnssRules())
        assert used.valid is (s.hdop < 1.0), used.reason
