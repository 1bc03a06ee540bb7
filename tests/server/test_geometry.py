"""The zone's surveyed geometry through the API, the form, the region and the device sync."""

from __future__ import annotations

import json

import pytest
from web_support import SETTINGS, SETTINGS_FORM, _browser_login, _csrf

#: The golden vectors' site: the RSU on the Lagos-Ibadan Expressway, its zone 80 m east.
GEOMETRY = {
    "carriageway": 92,
    "zone_lat_deg": 6.6546686,
    "zone_lon_deg": 3.4043228,
    "rsu_lat_deg": 6.6547,
    "rsu_lon_deg": 3.4036,
    "marker_enabled": True,
    "marker_distance_m": 150.0,
    "marker_rate_hz": 100.0,
}


def _desired(client, admin, rsu_id: int = 1) -> dict:
    return client.get(f"/api/v1/rsus/{rsu_id}/desired", headers=admin).json()


def test_geometry_is_stored_versioned_audited_and_synced_to_the_device(client, api) -> None:
    admin = api.login()
    dev = api.device(api.add_rsu(admin, 1))
    first = _desired(client, admin)
    assert (first["zone_lat_deg"], first["marker_enabled"], first["marker_rate_hz"]) == (
        None,
        False,
        100.0,
    )
    r = client.put("/api/v1/rsus/1/desired", json={**SETTINGS, **GEOMETRY}, headers=admin)
    assert r.status_code == 200, r.text
    assert r.json()["version"] == 2
    assert {k: r.json()[k] for k in GEOMETRY} == GEOMETRY
    # the same document again changes nothing: no new version, no audit entry
    again = client.put("/api/v1/rsus/1/desired", json={**SETTINGS, **GEOMETRY}, headers=admin)
    assert again.json()["version"] == 2
    audit = client.get("/api/v1/audit", headers=admin).json()
    changes = [e for e in audit if e["action"] == "settings.desired" and e["target"] == "rsu:1"]
    assert len(changes) == 1
    assert changes[0]["before"]["zone_lat_deg"] is None
    assert changes[0]["after"]["zone_lat_deg"] == 6.6546686
    assert changes[0]["after"]["marker_distance_m"] == 150.0
    # the device receives it, and the agent's settings take it as it is
    sync = client.post("/api/v1/device/sync", json={"desired_version": 1}, headers=dev).json()
    from rfbump.rsu.settings import RsuSettings

    applied = RsuSettings.from_dict(sync["desired"])
    assert (applied.zone_lat_deg, applied.announced_marker_m) == (6.6546686, 150.0)
    # and its report of them is stored as it is
    report = {**sync["desired"], "version": 2}
    r = client.post("/api/v1/device/sync", json={"desired_version": 2, "reported": report},
                    headers=dev)  # fmt: skip
    assert r.status_code == 200, r.text
    shadow = client.get("/api/v1/rsus/1/shadow", headers=admin).json()
    assert shadow["in_sync"] is True
    assert shadow["reported"]["rsu_lon_deg"] == 3.4036


@pytest.mark.parametrize(
    ("change", "field", "words"),
    [
        ({"zone_lat_deg": 6.65466861}, "zone_lat_deg", "at most 7 decimals"),
        ({"zone_lon_deg": None}, "zone_lon_deg", "together"),
        ({"carriageway": None}, "carriageway", "a bearing when zone_lat_deg"),
        ({"zone_lat_deg": 6.6727}, "zone_lat_deg", "within 1000 m of the RSU position"),
        ({"marker_distance_m": None}, "marker_distance_m", "when the marker is enabled"),
        ({"marker_distance_m": 1000.5}, "marker_distance_m", "[0, 1000]"),
        ({"marker_rate_hz": 500.0}, "marker_rate_hz", "(0, 200] Hz"),
    ],
)
def test_geometry_the_rsu_would_refuse_is_refused_with_a_reason(
    client, api, change, field, words
) -> None:
    admin = api.login()
    api.add_rsu(admin, 1)
    r = client.put("/api/v1/rsus/1/desired", json={**SETTINGS, **GEOMETRY, **change},
                   headers=admin)  # fmt: skip
    assert r.status_code == 422, r.text
    assert r.json()["detail"]["field"] == field
    assert words in r.json()["detail"]["reason"]
    assert _desired(client, admin)["version"] == 1


@pytest.mark.parametrize(
    ("field", "value"),
    [("zone_lat_deg", "6.65"), ("zone_lat_deg", True), ("zone_lat_deg", 91.0),
     ("zone_lon_deg", -180.0), ("zone_lon_deg", 180.5), ("rsu_lat_deg", [6.6]),
     ("marker_enabled", "yes"), ("marker_enabled", 1), ("marker_distance_m", "150"),
     ("marker_distance_m", -1.0), ("marker_rate_hz", 0.0), ("marker_rate_hz", None)],
)  # fmt: skip
def test_geometry_is_not_coerced(client, api, field: str, value: object) -> None:
    admin = api.login()
    api.add_rsu(admin, 1)
    r = client.put("/api/v1/rsus/1/desired", json={**SETTINGS, **GEOMETRY, field: value},
                   headers=admin)  # fmt: skip
    assert r.status_code == 422, (field, value, r.text)
    assert r.json()["detail"][0]["loc"][:2] == ["body", field]
    assert "input" not in r.text
    assert _desired(client, admin)["version"] == 1


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity", "1e400"])
def test_non_finite_geometry_is_422(client, api, token: str) -> None:
    admin = api.login()
    api.add_rsu(admin, 1)
    body = json.dumps({**SETTINGS, **GEOMETRY}).replace("6.6546686", token)
    r = client.put("/api/v1/rsus/1/desired", content=body,
                   headers={"content-type": "application/json", **admin})  # fmt: skip
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"][:2] == ["body", "zone_lat_deg"]


def _regional_certificate(rsu_id: int) -> str:
    from rfbump.protocol import (
        Permissions,
        Region,
        certificate_to_pem,
        generate_private_key,
        issue_certificate,
    )

    cert = issue_certificate(
        generate_private_key(),
        rsu_id=rsu_id,
        rsu_public_key=generate_private_key(),
        not_before_s=0,
        not_after_s=2**31,
        permissions=Permissions(6.0, 20.0, Region(6.6547, 3.4036, 500)),
    )
    return certificate_to_pem(cert).decode()


def test_a_certificate_region_bounds_the_geometry(client, api) -> None:
    admin = api.login()
    api.add_rsu(admin, 4, certificate=_regional_certificate(4))
    rsu = client.get("/api/v1/rsus/4", headers=admin).json()
    assert _desired(client, admin, 4)["enabled"] is False  # until the survey is entered
    assert rsu["permissions"] == {
        "min_zone_speed_kmh": 6.0,
        "max_zone_length_m": 20.0,
        "region_lat_deg": 6.6547,
        "region_lon_deg": 3.4036,
        "region_radius_m": 500.0,
    }
    inside = {**SETTINGS, **GEOMETRY}
    assert client.put("/api/v1/rsus/4/desired", json=inside, headers=admin).status_code == 200
    # 1.1 km east, RSU and zone both: outside the 500 m region
    outside = {**inside, "zone_lon_deg": 3.4143228, "rsu_lon_deg": 3.4136}
    r = client.put("/api/v1/rsus/4/desired", json=outside, headers=admin)
    assert r.status_code == 422
    assert r.json()["detail"]["field"] == "zone_lat_deg"
    assert "region of the RSU's certificate" in r.json()["detail"]["reason"]
    assert "within 500 m of (6.6547000, 3.4036000)" in r.json()["detail"]["reason"]
    # under a region an enabled zone must be named: every IVU would refuse a beacon without it
    unsurveyed = {**SETTINGS}
    r = client.put("/api/v1/rsus/4/desired", json=unsurveyed, headers=admin)
    assert r.status_code == 422
    assert "give the surveyed zone start" in r.json()["detail"]["reason"]
    assert _desired(client, admin, 4)["version"] == 2


def test_the_server_can_allow_less_than_1_km_between_rsu_and_zone(make_client, api) -> None:
    client = make_client(max_zone_distance_m=50.0)
    api.client = client
    admin = api.login()
    api.add_rsu(admin, 1)
    r = client.put("/api/v1/rsus/1/desired", json={**SETTINGS, **GEOMETRY}, headers=admin)
    assert r.status_code == 422
    assert "within 50 m of the RSU position" in r.json()["detail"]["reason"]


def test_the_dashboard_form_sets_and_clears_the_geometry(client, api) -> None:
    admin = api.login()
    api.add_rsu(admin, 1)
    _browser_login(client)
    page = client.get("/rsus/1").text
    for key in ("zone_lat_deg", "zone_lon_deg", "rsu_lat_deg", "rsu_lon_deg",
                "marker_enabled", "marker_distance_m", "marker_rate_hz"):  # fmt: skip
        assert f'id="{key}"' in page
    form = {**SETTINGS_FORM, "csrf": _csrf(page), "carriageway": "92",
            "zone_lat_deg": "6.6546686", "zone_lon_deg": "3.4043228", "rsu_lat_deg": "6.6547",
            "rsu_lon_deg": "3.4036", "marker_enabled": "on", "marker_distance_m": "150",
            "marker_rate_hz": "50"}  # fmt: skip
    r = client.post("/rsus/1/settings", data=form, follow_redirects=False)
    assert r.status_code == 303, r.text[:300]
    d = _desired(client, admin)
    assert (d["zone_lat_deg"], d["marker_enabled"], d["marker_rate_hz"]) == (6.6546686, True, 50.0)
    assert 'value="6.6546686"' in client.get("/rsus/1").text
    # bad input: the message names the field, the page keeps what was typed
    csrf = _csrf(client.get("/rsus/1").text)
    for field, value, words in (
        ("zone_lat_deg", "٦.٦", "zone_lat_deg: Input should be a valid number"),
        ("zone_lat_deg", "nan", "zone_lat_deg: Input should be a valid number"),
        ("rsu_lon_deg", "200", "rsu_lon_deg: Input should be less than or equal to 180"),
        ("zone_lat_deg", "6.6727", "within 1000 m of the RSU position"),
        ("marker_distance_m", "", "a distance when the marker is enabled"),
    ):
        bad = {**form, "version": "2", "csrf": csrf, field: value}
        r = client.post("/rsus/1/settings", data=bad)
        assert r.status_code == 422, (field, value, r.status_code)
        assert words in r.text, (field, value)
    # emptied, the fields mean "not surveyed" again
    cleared = {**form, "version": "2", "csrf": csrf, "zone_lat_deg": "", "zone_lon_deg": "",
               "rsu_lat_deg": "", "rsu_lon_deg": "", "marker_enabled": ""}  # fmt: skip
    r = client.post("/rsus/1/settings", data=cleared, follow_redirects=False)
    assert r.status_code == 303
    d = _desired(client, admin)
    assert (d["zone_lat_deg"], d["rsu_lon_deg"], d["marker_enabled"]) == (None, None, False)
    assert d["marker_distance_m"] == 150.0  # the survey of the marker is kept, it is just off
