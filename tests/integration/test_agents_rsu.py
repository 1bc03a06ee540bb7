"""The RSU agent as a real process: beacons, restarts, bad settings, schedule, serial replug."""

from __future__ import annotations

import contextlib
import json
import os
import pathlib
import pty
import signal
import subprocess
import sys
import time
import tty
import urllib.request
from collections.abc import Iterator
from typing import Any

import pytest

from rfbump import errors
from rfbump import protocol as p
from rfbump.agents.provision import SiteKeys, provision_site
from rfbump.backends.radio import open_radio, unpack_envelope
from rfbump.backends.serial_radio import SerialDeframer
from rfbump.errors import RfBumpError

pytestmark = pytest.mark.integration


def _free_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


@pytest.fixture(scope="module")
def keys(tmp_path_factory: pytest.TempPathFactory) -> SiteKeys:
    return provision_site(tmp_path_factory.mktemp("keys"), rsu_id=7)


def _config(tmp: pathlib.Path, keys: SiteKeys, radio: str, **rsu: Any) -> pathlib.Path:
    lines = [
        "[rsu]",
        "rsu_id = 7",
        f'key_file = "{keys.rsu_key}"',
        f'certificate_file = "{keys.rsu_certificate}"',
        'state_dir = "state"',
        'settings_file = "settings.toml"',
        "status_interval_s = 0.2",
        "seq_block = 50",
    ]
    lines += [f"{k} = {json.dumps(v)}" for k, v in rsu.items()]
    path = tmp / "rsu.toml"
    path.write_text("\n".join(lines) + "\n\n" + radio, encoding="utf-8")
    return path


def _start(config: pathlib.Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "rfbump", "rsu", "run", "--config", str(config)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _run_to_end(config: pathlib.Path) -> subprocess.CompletedProcess[str]:
    """Run an agent that is expected to refuse to start."""
    return subprocess.run(
        [sys.executable, "-m", "rfbump", "rsu", "run", "--config", str(config)],
        capture_output=True,
        text=True,
        timeout=60,
    )


def _stop(proc: subprocess.Popen[str]) -> tuple[int, list[dict[str, Any]], str]:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=20)
    events = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    return proc.returncode, events, err


class Listener:
    """An IVU-side receiver that verifies what it hears."""

    def __init__(self, port: int, keys: SiteKeys) -> None:
        self.radio = open_radio("udp", port=port)
        self.verifier = p.Verifier([p.load_public_key_pem(keys.root_public.read_bytes())])

    def collect(self, seconds: float) -> list[p.Beacon]:
        return [m for m in self.collect_all(seconds) if isinstance(m, p.Beacon)]

    def collect_all(
        self,
        seconds: float,
        position: tuple[float, float] | None = None,
        refused: list[Exception] | None = None,
    ) -> list[object]:
        """Every frame the verifier accepts (at the receiver's ``position``, if given)."""
        out: list[object] = []
        end = time.time() + seconds
        while time.time() < end:
            msg = self.radio.recv(timeout_s=0.1)
            if msg is None:
                continue
            try:
                got = self.verifier.process(msg.data, int(time.time() * 1000), position)
            except RfBumpError as exc:
                if refused is not None:
                    refused.append(exc)
                continue
            out.append(got)
        return out

    def wait_first(self, timeout_s: float = 30.0) -> None:
        """Until the agent (a fresh Python process) is up and beaconing."""
        end = time.time() + timeout_s
        while time.time() < end:
            if self.collect(0.2):
                return
        raise AssertionError("no beacon from the RSU agent")

    def close(self) -> None:
        self.radio.close()


@pytest.fixture
def site(tmp_path: pathlib.Path, keys: SiteKeys) -> Iterator[tuple[pathlib.Path, Listener, int]]:
    port = _free_port()
    (tmp_path / "settings.toml").write_text("version = 1\nzone_speed_kmh = 6.0\n")
    listener = Listener(port, keys)
    yield tmp_path, listener, port
    listener.close()


RADIO = '[radio]\nbackend = "udp"\nport = {port}\n'
#: The golden vectors' site: an RSU on a carriageway heading 92 degrees, its zone 80 m on.
SURVEYED = (
    "version = 1\nzone_speed_kmh = 6.0\ncarriageway = 92\n"
    "zone_lat_deg = 6.6546686\nzone_lon_deg = 3.4043228\n"
    "rsu_lat_deg = 6.6547\nrsu_lon_deg = 3.4036\n"
)
MARKER = "marker_enabled = true\nmarker_distance_m = 150.0\nmarker_rate_hz = 100.0\n"


def test_signed_beacons_at_10_hz_and_certificates(site: Any, keys: SiteKeys) -> None:
    tmp, listener, port = site
    proc = _start(_config(tmp, keys, RADIO.format(port=port)))
    try:
        listener.wait_first()
        beacons = listener.collect(3.0)
    finally:
        code, events, _ = _stop(proc)
    assert code == 0
    assert 24 <= len(beacons) <= 36  # 10 Hz for 3 s, every one verified
    seqs = [b.seq for b in beacons]
    assert seqs == sorted(seqs)
    assert all(b.zone_speed_kmh == 6.0 and b.enabled for b in beacons)
    assert listener.verifier.certificate_count == 1
    kinds = {e["event"] for e in events}
    assert {"start", "settings_applied", "beaconing", "stop"} <= kinds
    status = json.loads((tmp / "state" / "status.json").read_text())
    assert status["certificates_sent"] >= 3
    assert status["power"]["mode"] == "normal"


def test_sequence_numbers_never_repeat_across_kill_9(site: Any, keys: SiteKeys) -> None:
    tmp, listener, port = site
    config = _config(tmp, keys, RADIO.format(port=port))
    seen: list[int] = []
    for _ in range(3):
        proc = _start(config)
        listener.wait_first()
        beacons = listener.collect(1.0)
        proc.kill()  # a crash: no goodbye, no final write
        proc.wait(timeout=10)
        seen += [b.seq for b in beacons]
        listener.verifier = p.Verifier([p.load_public_key_pem(keys.root_public.read_bytes())])
    assert len(seen) > 20
    assert len(set(seen)) == len(seen)
    assert seen == sorted(seen)


def test_corrupted_settings_file_is_refused_and_last_good_kept(site: Any, keys: SiteKeys) -> None:
    tmp, listener, port = site
    config = _config(tmp, keys, RADIO.format(port=port), settings_poll_s=0.2)
    (tmp / "settings.toml").write_text("version = 2\nzone_speed_kmh = 8.0\n")
    proc = _start(config)
    try:
        listener.wait_first()
        assert {b.zone_speed_kmh for b in listener.collect(1.0)} == {8.0}
        (tmp / "settings.toml").write_bytes(b"version = 3\nzone_speed_kmh = \x00\xff garbage [")
        time.sleep(1.0)
        after = listener.collect(1.0)
        status = json.loads((tmp / "state" / "status.json").read_text())
    finally:
        code, events, _ = _stop(proc)
    assert code == 0
    assert after
    assert {b.zone_speed_kmh for b in after} == {8.0}  # still beaconing the last good settings
    rejected = [e for e in events if e["event"] == "settings_rejected"]
    assert rejected
    assert "settings.toml" in rejected[0]["error"]
    assert "not valid TOML" in rejected[0]["error"] or "UTF-8" in rejected[0]["error"]
    assert status["settings_version"] == 2
    assert status["settings_error"]
    assert status["health"] == "degraded"

    # Restarted with the corrupted file still there: it starts on the last good settings.
    proc = _start(config)
    try:
        listener.wait_first()
        again = listener.collect(1.0)
    finally:
        code, events, _ = _stop(proc)
    assert code == 0
    assert {b.zone_speed_kmh for b in again} == {8.0}
    assert any(e["event"] == "settings_rejected" for e in events)


def test_corrupted_settings_without_last_good_refuses_to_start(
    tmp_path: pathlib.Path, keys: SiteKeys
) -> None:
    (tmp_path / "settings.toml").write_text("zone_speed_kmh = 99\n")
    config = _config(tmp_path, keys, RADIO.format(port=_free_port()))
    proc = _run_to_end(config)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1
    assert "zone_speed_kmh" in lines[0]
    assert "refusing to start" in lines[0]


def test_settings_beyond_the_certificate_are_refused(site: Any, keys: SiteKeys) -> None:
    tmp, listener, port = site
    (tmp / "settings.toml").write_text("version = 1\nzone_speed_kmh = 6.0\n")
    config = _config(tmp, keys, RADIO.format(port=port), settings_poll_s=0.2)
    proc = _start(config)
    try:
        listener.wait_first()
        # the certificate allows >= 5 km/h; 4.5 would be refused by every IVU
        (tmp / "settings.toml").write_text("version = 2\nzone_speed_kmh = 4.5\n")
        time.sleep(0.8)
        after = listener.collect(1.0)
    finally:
        _, events, _ = _stop(proc)
    assert {b.zone_speed_kmh for b in after} == {6.0}
    assert any("below the certificate's minimum" in e.get("error", "") for e in events)


def test_outside_the_schedule_it_beacons_disabled_at_1_hz(site: Any, keys: SiteKeys) -> None:
    tmp, listener, port = site
    # A window that is certainly not now: one hour, twelve hours from now, on one day.
    from datetime import UTC, datetime, timedelta

    start = (datetime.now(UTC) + timedelta(hours=12)).astimezone(
        __import__("zoneinfo").ZoneInfo("Africa/Lagos")
    )
    day = ["mon", "tue", "wed", "thu", "fri", "sat", "sun"][start.weekday()]
    (tmp / "settings.toml").write_text(
        f'version = 1\n[[schedule]]\ndays = ["{day}"]\nstart = "{start:%H}:00"\n'
        f'end = "{(start + timedelta(hours=1)):%H}:00"\n'
    )
    proc = _start(_config(tmp, keys, RADIO.format(port=port)))
    try:
        listener.wait_first()
        beacons = listener.collect(3.0)
    finally:
        _stop(proc)
    assert 2 <= len(beacons) <= 5  # 1 Hz, not 10
    assert not any(b.enabled for b in beacons)
    now_ms = time.time() * 1000
    assert all(b.valid_until_ms <= now_ms + 13 * 3600 * 1000 for b in beacons)


def test_low_battery_keeps_beaconing_at_a_lower_rate(site: Any, keys: SiteKeys) -> None:
    tmp, listener, port = site
    config = _config(tmp, keys, RADIO.format(port=port) + "\n[power]\ninitial_soc = 0.2\n")
    proc = _start(config)
    try:
        listener.wait_first()
        beacons = listener.collect(3.0)
        status = json.loads((tmp / "state" / "status.json").read_text())
    finally:
        _stop(proc)
    assert status["power"]["mode"] == "low"
    assert 8 <= len(beacons) <= 16  # 4 Hz
    assert all(b.enabled for b in beacons)


def test_health_endpoint_and_status_command(site: Any, keys: SiteKeys) -> None:
    tmp, listener, port = site
    health_port = _free_port()
    import socket

    with socket.socket() as s:  # a free TCP port
        s.bind(("127.0.0.1", 0))
        health_port = s.getsockname()[1]
    config = _config(tmp, keys, RADIO.format(port=port), health_port=health_port)
    proc = _start(config)
    try:
        listener.wait_first()
        listener.collect(1.0)
        with urllib.request.urlopen(f"http://127.0.0.1:{health_port}/health", timeout=5) as r:
            health = json.loads(r.read())
        shown = subprocess.run(
            [sys.executable, "-m", "rfbump", "rsu", "status", "--config", str(config), "--json"],
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        _stop(proc)
    assert health["health"] == "ok"
    assert health["rsu_id"] == 7
    assert health["beacons_sent"] > 5
    st = json.loads(shown.stdout)
    assert st["stale"] is False
    assert st["settings_version"] == 1


def _pty(link: pathlib.Path) -> int:
    master, slave = pty.openpty()
    tty.setraw(master)
    name = os.ttyname(slave)
    os.close(slave)
    if link.is_symlink():
        link.unlink()
    link.symlink_to(name)
    os.set_blocking(master, False)
    return master


def _read_beacons(master: int, seconds: float) -> list[p.Beacon]:
    d = SerialDeframer()
    out: list[p.Beacon] = []
    end = time.time() + seconds
    while time.time() < end:
        try:
            chunk = os.read(master, 4096)
        except (BlockingIOError, OSError):  # EIO: no one has the other end open (yet)
            time.sleep(0.02)
            continue
        for payload in d.feed(chunk):
            frame, _ = unpack_envelope(payload)
            msg = p.decode_frame(frame)
            if isinstance(msg, p.Beacon):
                out.append(msg)
    return out


def test_serial_link_unplugged_and_plugged_back(tmp_path: pathlib.Path, keys: SiteKeys) -> None:
    pytest.importorskip("serial", reason="the serial extra (pyserial) is not installed")
    (tmp_path / "settings.toml").write_text("version = 1\n")
    link = tmp_path / "ttyRADIO"
    master = _pty(link)
    radio = f'[radio]\nbackend = "serial"\nport = "{link}"\nreconnect_s = 0.2\n'
    proc = _start(_config(tmp_path, keys, radio))
    try:
        before: list[p.Beacon] = []
        deadline = time.time() + 30
        while not before and time.time() < deadline:  # the agent's start-up
            before = _read_beacons(master, 0.2)
        before += _read_beacons(master, 2.0)
        os.close(master)  # unplugged
        time.sleep(1.5)
        assert proc.poll() is None  # the agent lives on
        master = _pty(link)  # plugged back in under the same name
        after = _read_beacons(master, 2.5)
    finally:
        code, events, _ = _stop(proc)
        os.close(master)
    assert code == 0
    assert len(before) >= 10
    assert len(after) >= 5
    assert after[0].seq > before[-1].seq
    assert any(e["event"] == "radio_error" for e in events)


def test_signed_beacons_say_where_the_zone_is_and_the_marker_sends_on_its_radio(
    site: Any, keys: SiteKeys
) -> None:
    """The surveyed geometry is in every signed beacon; the marker's frames (on a second
    UDP radio) count for a receiver because the verified beacons announce them."""
    tmp, listener, port = site
    marker_port = _free_port()
    (tmp / "settings.toml").write_text(SURVEYED + MARKER)
    radios = RADIO.format(port=port) + f'\n[marker_radio]\nbackend = "udp"\nport = {marker_port}\n'
    marker_rx = open_radio("udp", port=marker_port)
    proc = _start(_config(tmp, keys, radios))
    refused: list[Exception] = []
    try:
        listener.wait_first()
        near = listener.collect_all(1.0, position=(6.6550, 3.4030))
        far = listener.collect_all(1.0, position=(9.0765, 7.3986), refused=refused)  # Abuja
        while marker_rx.recv(timeout_s=0.0) is not None:
            pass  # what queued while the beacons were checked
        # an IVU listens to both: beacons (announcing the marker) and marker frames
        frames, marker_ok, t_end = [], 0, time.time() + 2.0
        while time.time() < t_end:
            for radio in (listener.radio, marker_rx):
                msg = radio.recv(timeout_s=0.005)
                if msg is None:
                    continue
                if radio is marker_rx:
                    frames.append(msg.data)
                with contextlib.suppress(RfBumpError):
                    got = listener.verifier.process(msg.data, int(time.time() * 1000))
                    marker_ok += isinstance(got, p.MarkerFrame)
    finally:
        _, events, _ = _stop(proc)
        marker_rx.close()
    beacons = [m for m in near if isinstance(m, p.Beacon)]
    assert len(beacons) >= 7
    for b in beacons:
        assert (b.zone_lat_deg, b.zone_lon_deg) == (6.6546686, 3.4043228)
        assert (b.rsu_lat_deg, b.rsu_lon_deg) == (6.6547, 3.4036)
        assert (b.bearing_deg, b.marker_distance_m) == (92.0, 150.0)
    # relayed 516 km away, the same genuine beacons are refused, every one
    assert not [m for m in far if isinstance(m, p.Beacon)]
    assert any(isinstance(e, errors.ZoneTooFarError) for e in refused)
    decoded = [p.decode_frame(d) for d in frames]
    assert all(isinstance(m, p.MarkerFrame) and m.distance_m == 150.0 for m in decoded)
    assert 120 <= len(frames) <= 230  # about 100 Hz for 2 s
    seqs = [m.seq for m in decoded if isinstance(m, p.MarkerFrame)]
    assert seqs == sorted(seqs)  # no wrap in 2 s
    assert marker_ok >= len(frames) - 5  # each counts: a fresh verified beacon announces it
    assert any(e["event"] == "marker" and e["on"] for e in events)


def test_an_unsigned_rsu_sends_its_geometry_in_a_frame_once_a_second(
    tmp_path: pathlib.Path,
) -> None:
    """Compact beacons have no room for the geometry: a geometry frame a second carries
    it, and the receiver pairs it with that RSU's compact beacons; the marker frames go
    on the one radio."""
    port = _free_port()
    (tmp_path / "settings.toml").write_text(SURVEYED + MARKER)
    config = tmp_path / "rsu.toml"
    config.write_text(
        "[rsu]\nrsu_id = 9\nstate_dir = 'state'\nsettings_file = 'settings.toml'\n"
        "status_interval_s = 0.2\n\n" + RADIO.format(port=port),
        encoding="utf-8",
    )
    rx = open_radio("udp", port=port)
    verifier = p.Verifier([], allow_compact=True)
    proc = _start(config)
    kinds: dict[str, int] = {}
    paired: list[p.Beacon] = []
    try:
        end = time.time() + 30.0
        while time.time() < end and kinds.get("geometry", 0) < 4:
            msg = rx.recv(timeout_s=0.1)
            if msg is None:
                continue
            frame = p.parse_frame(msg.data)
            kinds[frame.frame_type.name.lower()] = kinds.get(frame.frame_type.name.lower(), 0) + 1
            try:
                got = verifier.process(msg.data, int(time.time() * 1000))
            except errors.UnannouncedMarkerError:
                continue  # a marker frame before the first beacon announced it
            if isinstance(got, p.Beacon) and got.has_geometry:
                paired.append(got)
    finally:
        _stop(proc)
        rx.close()
    assert kinds.get("geometry", 0) >= 4
    # 10 beacons and about 100 marker frames for each geometry frame
    assert 5 * kinds["geometry"] <= kinds["beacon_compact"] <= 15 * kinds["geometry"]
    assert kinds.get("marker", 0) >= 40 * kinds["geometry"]
    assert "beacon_secured" not in kinds
    assert len(paired) >= 20
    assert all(b.zone_lat_deg == 6.6546686 and b.marker_distance_m == 150.0 for b in paired)


def test_settings_naming_a_zone_outside_the_certificates_region_are_refused(
    tmp_path: pathlib.Path,
) -> None:
    keys = provision_site(
        tmp_path / "keys", rsu_id=7, region=p.Region(lat_deg=6.6547, lon_deg=3.4036, radius_m=500)
    )
    port = _free_port()
    (tmp_path / "settings.toml").write_text(SURVEYED)
    listener = Listener(port, keys)
    config = _config(tmp_path, keys, RADIO.format(port=port), settings_poll_s=0.2)
    proc = _start(config)
    try:
        listener.wait_first()
        # 1.1 km east: outside the 500 m the certificate allows (and within the 1 km of the
        # RSU position the settings allow? no: so move the RSU with it)
        (tmp_path / "settings.toml").write_text(
            SURVEYED.replace("version = 1", "version = 2")
            .replace("3.4043228", "3.4143228")
            .replace("rsu_lon_deg = 3.4036", "rsu_lon_deg = 3.4136")
        )
        time.sleep(0.8)
        after = listener.collect(1.0)
    finally:
        _, events, _ = _stop(proc)
        listener.close()
    assert after
    assert {b.zone_lon_deg for b in after} == {3.4043228}
    assert any("outside the certificate's region" in e.get("error", "") for e in events)


def test_a_zone_farther_from_the_rsu_than_the_site_allows_is_refused(
    tmp_path: pathlib.Path, keys: SiteKeys
) -> None:
    """``max_zone_distance_m`` tightens the 1 km the settings allow: 80 m is too far at 50."""
    (tmp_path / "settings.toml").write_text(SURVEYED)
    config = _config(tmp_path, keys, RADIO.format(port=_free_port()), max_zone_distance_m=50.0)
    proc = _run_to_end(config)
    assert proc.returncode == 2
    assert "within 50 m of the RSU position" in proc.stderr
    assert "rsu.max_zone_distance_m" in proc.stderr
    assert "Traceback" not in proc.stderr
