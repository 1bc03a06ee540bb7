"""The dashboard in a real browser: Debian's Chromium, headless, driven by Playwright.

As a newcomer would: ``rfbump serve``, ``rfbump rsu register`` twice, two
``rfbump rsu run --config ... --credentials ...`` agents beaconing over UDP on
loopback. Log in, see the fleet, change settings on two RSUs' pages, and check
that each change reaches that agent's *beacons* (decoded off the wire) and
that the dashboard then shows it applied. Screenshots go to the test's
temporary directory, or to ``$RFBUMP_SCREENSHOT_DIR`` if set (the README's).
"""

from __future__ import annotations

import math
import os
import pathlib
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest

pytestmark = [pytest.mark.browser, pytest.mark.integration]

CHROMIUM = "/usr/bin/chromium"
ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
ADMIN_PASSWORD = "admin-password-for-tests"


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    sync_api = pytest.importorskip("playwright.sync_api")
    if not shutil.which(CHROMIUM):
        if os.environ.get("CI"):
            pytest.fail("Chromium is missing: `make system-deps` installs Debian's chromium")
        pytest.skip("BROWSER TESTS SKIPPED: /usr/bin/chromium is not installed")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        yield b
        b.close()


def _history(rsu: int, days: float = 7.0, step_s: float = 1800.0) -> list[dict[str, Any]]:
    """A week of plausible telemetry (solar by day, battery cycling) ending now."""
    now_ms = int(time.time() * 1000)
    n = int(days * 86400 / step_s)
    out = []
    for k in range(n):
        t_ms = now_ms - int((n - k) * step_s * 1000)
        hour = (t_ms / 3_600_000 + 1) % 24  # Lagos local time
        sun = max(0.0, math.sin(math.pi * (hour - 6.5) / 12.0))
        solar_w = 40.0 * sun * (0.85 + 0.1 * math.sin(k * 0.7 + rsu))
        soc = 0.55 + 0.3 * math.sin(math.pi * (hour - 10.0) / 12.0) - 0.03 * rsu
        out.append({
            "at_ms": t_ms, "battery_soc": round(min(max(soc, 0.05), 1.0), 3),
            "solar_power_w": round(solar_w, 2), "consumption_w": 2.4,
            "beacons_sent": 10 * k, "uptime_s": k * step_s, "errors": 0,
        })  # fmt: skip
    return out


class BeaconListener:
    """Receive an agent's beacons on a loopback UDP port and keep the last one."""

    def __init__(self) -> None:
        from rfbump.backends.radio import open_radio
        from rfbump.server.pgcluster import free_port

        self.port = free_port()
        self.radio = open_radio("udp", address="127.0.0.1", port=self.port, listen=True)
        self.last: Any = None
        self.geometry: Any = None
        self.count = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        from rfbump.protocol import Beacon, GeometryFrame, decode_frame

        while not self._stop.is_set():
            msg = self.radio.recv(timeout_s=0.2)
            if msg is None:
                continue
            frame = decode_frame(msg.data)
            if isinstance(frame, Beacon):
                self.last = frame
                self.count += 1
            elif isinstance(frame, GeometryFrame):
                self.geometry = frame

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.radio.close()


def _reloaded(page: Any, selector: str) -> str:
    """Reload the page and return the text of ``selector``."""
    page.reload()
    return str(page.inner_text(selector))


def _rfbump(*args: str, cwd: pathlib.Path, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "rfbump", *args], cwd=cwd, env=env, capture_output=True,
        text=True, timeout=60, check=False,
    )  # fmt: skip


def test_change_in_the_browser_reaches_the_agents_beacons(
    browser, live_server_factory, sqlite_url, tmp_path
) -> None:
    from rfbump.rsu.sync import Credentials, ServerSync, wait_until

    # The agents sync once per poll interval the server suggests: 1 s here (10 s by default).
    server = live_server_factory(sqlite_url, RFBUMP_POLL_INTERVAL_S="1")
    shots = pathlib.Path(os.environ.get("RFBUMP_SCREENSHOT_DIR", tmp_path))
    shots.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "RFBUMP_ADMIN_PASSWORD": ADMIN_PASSWORD}
    sites = [
        (101, "Ibadan toll gate", "Lagos-Ibadan Expressway", "northbound", 7.3186, 3.8731),
        (102, "Ojota bus stop", "Ikorodu Road", "eastbound", 6.5874, 3.3795),
        (103, "Kara bridge", "Lagos-Ibadan Expressway", "southbound", 6.6547, 3.4036),
    ]
    for rsu_id, name, road, cw, lat, lon in sites:
        r = _rfbump(
            "rsu", "register", "--server", server.url, "--id", str(rsu_id), "--name", name,
            "--road", road, "--carriageway", cw, "--latitude", str(lat), "--longitude", str(lon),
            "--out", f"rsu{rsu_id}.json", cwd=tmp_path, env=env,
        )  # fmt: skip
        assert r.returncode == 0, r.stderr
        assert f"registered RSU {rsu_id}" in r.stdout
        if rsu_id == 103:
            continue  # never heard from
        # Last week's telemetry, as an agent would have sent it (for the charts).
        creds = Credentials.load(tmp_path / f"rsu{rsu_id}.json")
        sync = ServerSync(creds, tmp_path / f"history{rsu_id}", batch_size=1000)
        for sample in _history(rsu_id - 100):
            sync.record(sample)
        sync.flush_telemetry()
        sync.close()
    # Two agents run; the third RSU stays offline (the dashboard must show that).
    listeners, agents = [], []
    for rsu_id in (101, 102):
        ear = BeaconListener()
        listeners.append(ear)
        (tmp_path / f"rsu{rsu_id}.toml").write_text(
            f'[rsu]\nrsu_id = {rsu_id}\nstate_dir = "state{rsu_id}"\nsettings_poll_s = 1.0\n'
            'status_interval_s = 0.5\ntelemetry_interval_s = 2.0\nlog = "agent.log"\n'
            f'[radio]\nbackend = "udp"\naddress = "127.0.0.1"\nport = {ear.port}\n'
            "listen = false\n"
        )
        agents.append(subprocess.Popen(
            [sys.executable, "-m", "rfbump", "rsu", "run", "--config", f"rsu{rsu_id}.toml",
             "--credentials", f"rsu{rsu_id}.json"],
            cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        ))  # fmt: skip
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    # The Content-Security-Policy allows no inline script or style: any the pages still
    # had would be refused, and Chromium says so on the console.
    violations: list[str] = []
    page.on(
        "console",
        lambda msg: violations.append(msg.text) if "Content Security Policy" in msg.text else None,
    )
    try:
        assert wait_until(lambda: all(e.last is not None for e in listeners), 60)
        assert listeners[0].last.zone_speed_kmh == 6.0
        assert listeners[1].last.enabled is True
        # Log in.
        page.goto(server.url + "/")
        assert page.url.endswith("/login")
        page.fill("#username", "admin")
        page.fill("#password", ADMIN_PASSWORD)
        page.screenshot(path=str(shots / "dashboard-login.png"))
        page.click("button[type=submit]")
        page.wait_for_url(server.url + "/")
        session = {c["name"]: c for c in page.context.cookies()}["rfbump_session"]
        assert session["httpOnly"] is True
        assert session["secure"] is True
        assert "rfbump_session" not in page.evaluate("document.cookie")
        # The fleet at a glance: both agents online and applied, the third offline.
        assert wait_until(lambda: _reloaded(page, "#fleet").count("applied v1") == 2, 30, 0.5)
        rows = page.locator("#fleet tbody tr[data-text]")
        assert rows.count() == 3
        text = page.inner_text("#fleet")
        assert "Ibadan toll gate" in text
        assert "Offline" in text
        page.screenshot(path=str(shots / "dashboard-fleet.png"), full_page=True)
        page.fill("#filter-q", "ojota")
        assert page.locator("#fleet tbody tr[data-text]:visible").count() == 1
        page.fill("#filter-q", "")
        # RSU 101: zone speed 8 km/h and a weekday schedule.
        page.click("text=Ibadan toll gate")
        page.wait_for_selector("#settings-form")
        page.fill("#zone_speed_kmh", "8")
        page.click("#add-window")
        row = page.locator("#schedule tr.win-row").last
        for day in ("mon", "tue", "wed", "thu", "fri", "sat", "sun"):
            row.locator(f"input[name$='_{day}']").check()
        row.locator("input[aria-label=start]").fill("00:00")
        row.locator("input[aria-label=end]").fill("23:59")
        page.click("#save")
        saved_at = time.monotonic()
        page.wait_for_selector("text=Saved: desired settings are now version 2")
        # The agent's beacons carry it within about one poll interval (1 s).
        assert wait_until(lambda: listeners[0].last.zone_speed_kmh == 8.0, 15)
        delay_s = time.monotonic() - saved_at
        print(f"browser save -> first 8 km/h beacon: {delay_s:.2f} s (poll interval 1 s)")
        assert wait_until(lambda: "settings applied (v2)" in _reloaded(page, "h1"), 20, 0.5)
        page.screenshot(path=str(shots / "dashboard-rsu.png"), full_page=True)
        # A refused change (a window overlapping another) says why, and goes nowhere.
        page.click("#add-window")
        row = page.locator("#schedule tr.win-row").last
        row.locator("input[name$='_mon']").check()
        row.locator("input[aria-label=start]").fill("07:00")
        row.locator("input[aria-label=end]").fill("09:00")
        page.click("#save")
        page.wait_for_selector("#form-error")
        assert "overlaps schedule[0] at mon 07:00" in page.inner_text("#form-error")
        page.screenshot(path=str(shots / "dashboard-refused.png"))
        # RSU 102: its surveyed geometry. An unsigned agent sends it in a geometry frame.
        page.goto(server.url + "/rsus/102")
        page.fill("#carriageway", "92")
        page.fill("#zone_lat_deg", "6.6546686")
        page.fill("#zone_lon_deg", "3.4043228")
        page.fill("#rsu_lat_deg", "6.6547")
        page.fill("#rsu_lon_deg", "3.4036")
        page.check("#marker_enabled")
        page.fill("#marker_distance_m", "150")
        page.click("#save")
        page.wait_for_selector("text=Saved: desired settings are now version 2")
        assert wait_until(
            lambda: (
                listeners[1].geometry is not None
                and listeners[1].geometry.zone_lat_deg == 6.6546686
                and listeners[1].geometry.marker_distance_m == 150.0
            ),
            15,
        )
        assert wait_until(lambda: listeners[1].last.bearing_deg == 92.0, 15)
        audit = page.inner_text("#audit")
        assert "zone_lat_deg: None → 6.6546686" in audit
        assert "marker_distance_m: None → 150.0" in audit
        # A zone start 2 km from the RSU is a survey slip: refused, nothing changes.
        page.fill("#zone_lat_deg", "6.6727")
        page.click("#save")
        page.wait_for_selector("#form-error")
        assert "within 1000 m of the RSU position" in page.inner_text("#form-error")
        # Switched off from the browser; its beacons say so.
        page.goto(server.url + "/rsus/102")
        page.uncheck("#enabled")
        page.click("#save")
        page.wait_for_selector("text=Saved")
        assert wait_until(lambda: listeners[1].last.enabled is False, 15)
        assert listeners[0].last.zone_speed_kmh == 8.0
        # An admin creates a viewer on the Users page; the viewer logs in and cannot edit.
        page.click("text=Users")
        page.fill("#new-username", "vera")
        page.fill("#new-password", "vera-password")
        page.select_option("#new-role", "viewer")
        page.click("#new-user button[type=submit]")
        page.wait_for_selector("text=Created viewer vera.")
        assert "vera" in page.inner_text("#users")
        page.click("header form button[type=submit]")  # log out
        page.wait_for_url(server.url + "/login")
        page.fill("#username", "vera")
        page.fill("#password", "vera-password")
        page.click("button[type=submit]")
        page.wait_for_url(server.url + "/")
        page.goto(server.url + "/rsus/101")
        assert "Viewers cannot change settings" in page.inner_text("#settings-form")
        assert violations == []
    finally:
        page.close()
        for a in agents:
            a.terminate()
        for a in agents:
            try:
                a.wait(15)
            except subprocess.TimeoutExpired:
                a.kill()
        for e in listeners:
            e.close()
    for a in agents:
        assert a.returncode == 0, a.stderr.read() if a.stderr else ""
