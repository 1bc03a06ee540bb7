"""Helpers of the server tests: settings as the API and the form take them, logging in."""

from __future__ import annotations

import re

#: A valid settings document as the API takes it.
SETTINGS = {
    "enabled": True,
    "zone_speed_kmh": 6.0,
    "zone_length_m": 20.0,
    "zone_offset_m": 80.0,
    "carriageway": 90,
    "timezone": "Africa/Lagos",
    "schedule": [],
}

SETTINGS_FORM = {
    "enabled": "on",
    "zone_speed_kmh": "8",
    "zone_length_m": "25",
    "zone_offset_m": "80",
    "carriageway": "90",
    "timezone": "Africa/Lagos",
    "version": "1",
    "w_0_mon": "on",
    "w_0_tue": "on",
    "w_0_start": "07:00",
    "w_0_end": "19:00",
}


def _csrf(html: str) -> str:
    m = re.search(r'name="csrf" value="([^"]+)"', html)
    assert m, "no CSRF token in the page"
    return m.group(1)


def _browser_login(client, username="admin", password="admin-password-for-tests"):
    page = client.get("/login")
    r = client.post(
        "/login",
        data={"username": username, "password": password, "csrf": _csrf(page.text)},
        follow_redirects=False,
    )
    return r
