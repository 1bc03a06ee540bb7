"""The GNSS interface: the fix, the usability rules, the registry, replay and fixed sources.

The backends' own tests: test_gnss_nmea.py (NMEA parsing, pyserial loop://),
test_gnss_gpsd.py (gpsd's JSON, a real gpsd under gpsfake), and the contract
every backend passes: test_gnss_contract.py.
"""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import pytest

from rfbump.backends import gnss
from rfbump.backends.gnss import (
    UERE_M,
    FixedSource,
    GnssFix,
    GnssRules,
    LineSplitter,
    ReplaySource,
    apply_rules,
    gnss_class,
    open_gnss,
)
from rfbump.errors import (
    BackendNotFoundError,
    BackendUnavailableError,
    GnssError,
    ParameterError,
    RfBumpError,
)

NAN = math.nan
RULES = GnssRules()


def fix(**changes: object) -> GnssFix:
    """A good 3-D fix at t = 100 s (HDOP 1, sigma 5 m, 10 m/s due east)."""
    base = GnssFix(
        time_s=100.0,
        lat_deg=52.0,
        lon_deg=4.0,
        sigma_m=UERE_M,
        course_deg=90.0,
        speed_mps=10.0,
        valid=True,
        hdop=1.0,
        mode=3,
        source="test",
        received_s=100.0,
    )
    return dataclasses.replace(base, **changes)  # type: ignore[arg-type]


# --- the usability rules ------------------------------------------------------------


class TestRules:
    def test_a_good_3d_fix_is_usable(self) -> None:
        out = apply_rules(fix(), 100.5, RULES)
        assert out.valid
        assert out.reason == ""
        assert out == fix()

    def test_a_2d_fix_is_usable(self) -> None:
        assert apply_rules(fix(mode=2), 100.0, RULES).valid

    def test_no_fix(self) -> None:
        out = apply_rules(fix(mode=0, valid=False, lat_deg=NAN, lon_deg=NAN), 100.0, RULES)
        assert not out.valid
        assert "no fix (mode 0)" in out.reason
        assert "no position" in out.reason

    def test_the_receivers_own_reason_comes_first(self) -> None:
        out = apply_rules(fix(valid=False, mode=0, reason="RMC status V (void)"), 100.0, RULES)
        assert out.reason.startswith("RMC status V (void)")

    def test_mode_alone_is_enough_to_refuse(self) -> None:
        assert not apply_rules(fix(mode=0), 100.0, RULES).valid

    def test_hdop_above_the_limit(self) -> None:
        out = apply_rules(fix(hdop=5.5, sigma_m=2.0), 100.0, RULES)
        assert not out.valid
        assert out.reason == "HDOP 5.5 > 5"
        assert apply_rules(fix(hdop=5.0, sigma_m=2.0), 100.0, RULES).valid  # the limit itself

    def test_unknown_hdop_is_not_held_against_a_fix(self) -> None:
        assert apply_rules(fix(hdop=NAN), 100.0, RULES).valid

    def test_sigma_above_the_limit_or_unknown(self) -> None:
        out = apply_rules(fix(sigma_m=10.5), 100.0, RULES)
        assert out.reason == "sigma 10.5 m > 10 m"
        out = apply_rules(fix(sigma_m=NAN), 100.0, RULES)
        assert out.reason == "no stated accuracy"

    def test_stale(self) -> None:
        assert apply_rules(fix(), 102.0, RULES).valid  # exactly max_age_s old
        out = apply_rules(fix(), 102.5, RULES)
        assert not out.valid
        assert out.reason == "stale: 2.50 s old > 2 s"

    def test_age_is_judged_by_arrival_not_by_the_receivers_clock(self) -> None:
        # a receiver whose UTC is a day off (or rolled over 1024 weeks) is still fresh
        assert apply_rules(fix(time_s=100.0 - 86400.0), 100.5, RULES).valid

    def test_without_arrival_time_the_fix_time_counts(self) -> None:
        assert apply_rules(fix(received_s=NAN, time_s=50.0), 51.0, RULES).valid
        assert not apply_rules(fix(received_s=NAN, time_s=50.0), 60.0, RULES).valid

    def test_a_fix_from_the_future_names_the_clock_mix_up(self) -> None:
        out = apply_rules(fix(received_s=1e9), 100.0, RULES)
        assert not out.valid
        assert "source's clock" in out.reason

    def test_recovery_keeps_no_state(self) -> None:
        assert not apply_rules(fix(hdop=9.0), 100.0, RULES).valid
        assert apply_rules(fix(), 100.0, RULES).valid

    def test_several_reasons_are_all_given(self) -> None:
        out = apply_rules(fix(hdop=7.0, sigma_m=35.0), 103.0, RULES)
        assert out.reason == "HDOP 7.0 > 5; sigma 35.0 m > 10 m; stale: 3.00 s old > 2 s"

    def test_course_blanked_below_the_speed(self) -> None:
        assert math.isnan(apply_rules(fix(speed_mps=0.9), 100.0, RULES).course_deg)
        assert apply_rules(fix(speed_mps=1.0), 100.0, RULES).course_deg == 90.0
        assert apply_rules(fix(speed_mps=NAN), 100.0, RULES).course_deg == 90.0

    def test_limits_are_configurable(self) -> None:
        strict = GnssRules(max_hdop=2.0, max_sigma_m=3.0, max_age_s=0.5, min_course_speed_mps=12.0)
        out = apply_rules(fix(hdop=2.5), 100.6, strict)
        assert out.reason == "HDOP 2.5 > 2; sigma 5.0 m > 3 m; stale: 0.60 s old > 0.5 s"
        assert math.isnan(out.course_deg)

    @pytest.mark.parametrize(
        ("field", "value"),
        [
            ("max_hdop", 0.0),
            ("max_hdop", NAN),
            ("max_sigma_m", -1.0),
            ("max_age_s", math.inf),
            ("min_course_speed_mps", -0.1),
            ("max_hdop", "5"),
        ],
    )
    def test_bad_limits_are_named(self, field: str, value: object) -> None:
        with pytest.raises(ParameterError, match=f"gnss.{field}"):
            GnssRules(**{field: value})  # type: ignore[arg-type]
        with pytest.raises(ParameterError, match=f"gnss.{field}"):
            ReplaySource(**{field: value})


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("time_s", NAN),
        ("lat_deg", 90.5),
        ("lon_deg", -181.0),
        ("sigma_m", -1.0),
        ("sigma_m", math.inf),
        ("speed_mps", -0.1),
        ("hdop", -1.0),
        ("course_deg", 360.0),
        ("mode", 1),
        ("received_s", math.inf),
    ],
)
def test_a_fix_checks_its_fields(field: str, value: object) -> None:
    with pytest.raises(ParameterError, match=f"GnssFix.{field}"):
        fix(**{field: value})


def test_nan_means_unknown_in_a_fix() -> None:
    f = fix(lat_deg=NAN, lon_deg=NAN, sigma_m=NAN, course_deg=NAN, speed_mps=NAN, hdop=NAN)
    assert f.stamp_s == 100.0


# --- replay and fixed sources ---------------------------------------------------------


def test_replay_gives_each_fix_when_it_falls_due() -> None:
    fixes = [fix(received_s=t, time_s=t) for t in (10.0, 11.0, 12.0)]
    with ReplaySource(iter(fixes)) as src:
        assert src.read(9.9) is None
        first = src.read(10.0)
        assert first is not None
        assert first.time_s == 10.0
        later = src.read(11.5)
        assert later is not None
        assert later.time_s == 11.0
        assert later.valid
        # after the last one, it goes stale rather than vanishing
        end = src.read(20.0)
        assert end is not None
        assert end.time_s == 12.0
        assert not end.valid
        assert "stale" in end.reason
        assert src.counters() == {"fixes": 3}


def test_replay_push_follows_the_list() -> None:
    src = ReplaySource([fix(received_s=1.0)]).open()
    src.push(fix(received_s=2.0, lat_deg=53.0))
    out = src.read(2.0)
    assert out is not None
    assert out.lat_deg == 53.0
    with pytest.raises(ParameterError, match="fix"):
        src.push((1.0, 2.0))  # type: ignore[arg-type]
    src.close()


def test_replay_refuses_what_is_not_a_fix_in_its_list() -> None:
    src = ReplaySource([fix(received_s=1.0), "not a fix"]).open()  # type: ignore[list-item]
    with pytest.raises(GnssError, match="expected GnssFix"):
        src.read(5.0)


def test_fixed_source_is_always_fresh() -> None:
    with open_gnss("fixed", lat_deg=52.1, lon_deg=4.3, sigma_m=1.5) as src:
        out = src.read(1234.5)
        assert out is not None
        assert out.valid
        assert (out.lat_deg, out.lon_deg, out.sigma_m, out.mode) == (52.1, 4.3, 1.5, 3)
        assert out.time_s == out.received_s == 1234.5
        assert out.speed_mps == 0.0
        assert math.isnan(out.course_deg)
    with pytest.raises(ParameterError, match=r"GnssFix\.lat_deg"):
        FixedSource(91.0, 0.0)


def test_read_before_open_is_refused() -> None:
    with pytest.raises(GnssError, match="open it first"):
        ReplaySource().read(0.0)


def test_default_now_is_the_sources_clock() -> None:
    t = [100.0]
    src = ReplaySource([fix(received_s=100.0)], clock=lambda: t[0]).open()
    out = src.read()
    assert out is not None
    assert out.valid
    t[0] = 103.0
    out = src.read()
    assert out is not None
    assert "stale" in out.reason
    with pytest.raises(ParameterError, match=r"gnss\.clock"):
        ReplaySource(clock=3.0)  # type: ignore[arg-type]


# --- registry ---------------------------------------------------------------------------


def test_backends_are_registered_by_name() -> None:
    assert gnss_class("replay") is ReplaySource
    assert gnss_class("fixed") is FixedSource
    assert gnss_class("gpsd").__name__ == "GpsdSource"


def test_unknown_backend_and_bad_options() -> None:
    with pytest.raises(BackendNotFoundError, match="available: fixed, gpsd, nmea, replay"):
        gnss_class("galileo-by-carrier-pigeon")
    with pytest.raises(GnssError, match="bad options"):
        open_gnss("replay", colour="blue")
    assert issubclass(GnssError, RfBumpError)
    pytest.importorskip("pynmea2", reason="the gnss extra (pynmea2) is not installed")
    with pytest.raises(GnssError, match=r"bad options.*port"):
        open_gnss("nmea")


def test_missing_dependency_fails_only_when_chosen(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(gnss.BACKENDS, "nmea", ("rfbump.backends._no_such_module", "X", "gnss"))
    with pytest.raises(BackendUnavailableError, match=r"pip install 'rfbump\[gnss\]'"):
        open_gnss("nmea", port="loop://")
    assert gnss_class("replay") is ReplaySource  # the others still load


def test_importing_the_interface_imports_no_optional_dependency() -> None:
    code = (
        "import sys, rfbump.backends.gnss, rfbump.backends.nmea_out; "
        "print(sorted(m for m in ('pynmea2', 'serial') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "pynmea2" not in out.stdout
    assert "serial" not in out.stdout


# --- the line splitter both stream backends use ---------------------------------------------


def test_line_splitter_holds_partial_lines_and_drops_long_ones() -> None:
    sp = LineSplitter(max_line_bytes=10)
    assert sp.feed(b"abc") == []
    assert sp.feed(b"def\r\nghi\n\n\rjk") == [b"abcdef", b"ghi"]
    assert sp.feed(b"l\n") == [b"jkl"]
    assert sp.feed(b"x" * 25) == []  # no end yet, and not buffered past the limit
    assert sp.feed(b"yyy\nok\n") == [b"ok"]
    assert sp.too_long == 1
    assert sp.feed(b"0123456789\n") == [b"0123456789"]  # the limit itself is kept
    sp.feed(b"half")
    sp.reset()
    assert sp.feed(b"new\n") == [b"new"]
