"""``rfbump beacon``: keygen, issue-cert, encode, decode, as a user runs them."""

from __future__ import annotations

import json
import os
import pathlib
import stat
import subprocess
import sys

import pytest

from rfbump import protocol as p
from rfbump.cli.main import main

T0_MS = 1_800_000_000_000


def run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    """Run the CLI in-process; return (exit code, stdout, stderr)."""
    try:
        main(list(args))
        code = 0
    except SystemExit as exc:
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def pki(tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]) -> pathlib.Path:
    for name in ("root", "rsu"):
        code, out, _ = run(capsys, "beacon", "keygen", "--out", str(tmp_path / f"{name}.pem"))
        assert code == 0, out
    code, out, err = run(
        capsys,
        "beacon",
        "issue-cert",
        "--root",
        str(tmp_path / "root.pem"),
        "--rsu-key",
        str(tmp_path / "rsu.pub.pem"),
        "--rsu-id",
        "7",
        "--not-before",
        "2027-01-01",
        "--days",
        "30",
        "--out",
        str(tmp_path / "rsu.cert"),
    )
    assert code == 0, err
    return tmp_path


def test_keygen_writes_0600_and_never_prints_the_key(
    pki: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mode = stat.S_IMODE((pki / "rsu.pem").stat().st_mode)
    assert mode == 0o600
    code, out, err = run(capsys, "beacon", "keygen", "--out", str(pki / "x.pem"), "--json")
    assert code == 0
    info = json.loads(out)
    assert info["private_key"] == str(pki / "x.pem")
    secret = (pki / "x.pem").read_text()
    body = "".join(secret.splitlines()[1:-1])
    assert body not in out + err
    assert "PRIVATE" not in out + err
    key = p.load_private_key_pem((pki / "x.pem").read_bytes())
    assert info["key_id"] == p.key_id(key).hex()


def test_keygen_refuses_to_overwrite(pki: pathlib.Path, capsys: pytest.CaptureFixture[str]) -> None:
    before = (pki / "rsu.pem").read_bytes()
    code, _, err = run(capsys, "beacon", "keygen", "--out", str(pki / "rsu.pem"))
    assert code == 2
    assert "--force" in err
    assert "Traceback" not in err
    assert (pki / "rsu.pem").read_bytes() == before


def test_certificate_permissions_readable_from_pem(pki: pathlib.Path) -> None:
    cert = p.load_certificate((pki / "rsu.cert").read_bytes())
    assert cert.permissions == p.Permissions(6.0, 20.0)  # the paper's defaults
    assert cert.rsu_id == 7
    assert cert.not_after_s - cert.not_before_s == 30 * 86_400


def test_encode_then_decode_with_trust(
    pki: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, err = run(
        capsys,
        "beacon",
        "encode",
        "--rsu-id",
        "7",
        "--seq",
        "3",
        "--time-ms",
        str(T0_MS),
        "--bearing-deg",
        "92.5",
        "--key",
        str(pki / "rsu.pem"),
        "--cert",
        str(pki / "rsu.cert"),
    )
    assert code == 0, err
    frame_hex = out.strip()
    assert len(bytes.fromhex(frame_hex)) == p.SECURED_BEACON_BYTES
    args = ["beacon", "decode", frame_hex, "--trust", str(pki / "root.pub.pem")]
    args += ["--cert", str(pki / "rsu.cert"), "--now-ms", str(T0_MS + 5), "--json"]
    code, out, err = run(capsys, *args)
    assert code == 0, err
    info = json.loads(out)
    assert info["verified"] is True
    assert info["fields"]["zone_speed_kmh"] == 6.0
    assert info["fields"]["bearing_deg"] == 92.5
    assert info["raw"]["speed_raw"] == 12
    # without the certificate the signer is unknown: one line, exit 2
    args = ["beacon", "decode", frame_hex, "--trust", str(pki / "root.pub.pem")]
    code, out, err = run(capsys, *args, "--now-ms", str(T0_MS))
    assert code == 2
    assert err.startswith("rfbump: error: unknown signer")
    # five seconds later the same frame is stale
    args = ["beacon", "decode", frame_hex, "--trust", str(pki / "root.pub.pem")]
    args += ["--cert", str(pki / "rsu.cert"), "--now-ms", str(T0_MS + 5000)]
    code, out, err = run(capsys, *args)
    assert code == 2
    assert "stale" in err


def test_compact_encode_warns_and_decode_says_unverified(
    capsys: pytest.CaptureFixture[str],
) -> None:
    code, out, err = run(capsys, "beacon", "encode", "--rsu-id", "1", "--seq", "1")
    assert code == 0
    assert "COMPACT" in err
    frame_hex = out.strip()
    assert len(bytes.fromhex(frame_hex)) == p.COMPACT_BEACON_BYTES
    code, out, _ = run(capsys, "beacon", "decode", frame_hex)
    assert code == 0
    assert "NOT VERIFIED" in out
    assert "(speed_raw = 12)" in out


def test_encode_from_an_rsu_settings_file(
    tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    settings = tmp_path / "rsu.toml"
    settings.write_text("zone_speed_kmh = 10.0\nzone_length_m = 25.0\ncarriageway = 270\n")
    code, out, err = run(
        capsys, "beacon", "encode", "--rsu-id", "2", "--seq", "9", "--settings", str(settings)
    )
    assert code == 0, err
    b = p.decode_frame(bytes.fromhex(out.strip()))
    assert isinstance(b, p.Beacon)
    assert (b.zone_speed_kmh, b.zone_length_m, b.bearing_deg) == (10.0, 25.0, 270.0)


@pytest.mark.parametrize(
    ("frame_hex", "message"),
    [
        ("5242", "truncated"),
        ("00" * 31, "bad magic"),
        ("zz", "hex digits"),
    ],
)
def test_decode_rejects_bad_input_in_one_line(
    capsys: pytest.CaptureFixture[str], frame_hex: str, message: str
) -> None:
    code, _, err = run(capsys, "beacon", "decode", frame_hex)
    assert code == 2
    assert message in err
    assert len(err.strip().splitlines()) == 1


def test_decode_golden_vector_as_a_real_process() -> None:
    golden = pathlib.Path(__file__).resolve().parents[1] / "golden"
    frame_hex = (golden / "beacon_compact.hex").read_text().strip()
    result = subprocess.run(
        [sys.executable, "-m", "rfbump", "beacon", "decode", frame_hex],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    assert "compact beacon: 31 bytes" in result.stdout
    assert "both carriageways" in result.stdout


def test_unwritable_key_path_is_one_line(
    tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, _, err = run(capsys, "beacon", "keygen", "--out", str(tmp_path / "no" / "x.pem"))
    assert code == 2
    assert "cannot write private key" in err
    assert "Traceback" not in err
    code, _, err = run(capsys, "beacon", "decode", "00", "--trust", str(tmp_path / "none.pem"))
    assert code == 2
    assert "cannot read public key" in err


# --- issue 23 ------------------------------------------------------------------------


def _encode(capsys: pytest.CaptureFixture[str], pki: pathlib.Path, *extra: str) -> str:
    code, out, err = run(
        capsys, "beacon", "encode", "--rsu-id", "7", "--seq", "1", "--time-ms", str(T0_MS),
        "--key", str(pki / "rsu.pem"), "--cert", str(pki / "rsu.cert"), *extra,
    )  # fmt: skip
    assert code == 0, err
    return out.strip()


def _trust(pki: pathlib.Path) -> list[str]:
    return ["--trust", str(pki / "root.pub.pem"), "--cert", str(pki / "rsu.cert")]


def test_a_beacon_valid_for_0_s_does_not_verify_after_its_instant(
    pki: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    frame_hex = _encode(capsys, pki, "--valid-for-s", "0")
    code, _, err = run(capsys, "beacon", "decode", frame_hex, *_trust(pki), "--now-ms", str(T0_MS))
    assert code == 0, err
    code, _, err = run(
        capsys, "beacon", "decode", frame_hex, *_trust(pki), "--now-ms", str(T0_MS + 5)
    )
    assert code == 2
    assert err.startswith("rfbump: error: expired beacon")


def test_encode_refuses_a_zone_the_certificate_does_not_permit(
    pki: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for option, value, words in (
        ("--zone-speed-kmh", "5.5", ">= 6 km/h, what this RSU's certificate permits"),
        ("--zone-length-m", "20.1", "<= 20 m, what this RSU's certificate permits"),
    ):
        code, out, err = run(
            capsys, "beacon", "encode", "--rsu-id", "7", "--seq", "1", option, value,
            "--key", str(pki / "rsu.pem"), "--cert", str(pki / "rsu.cert"),
        )  # fmt: skip
        assert code == 2, out
        assert option in err
        assert words in err
        assert out == ""
    # A disabled beacon asks for nothing: it may carry any speed.
    assert _encode(capsys, pki, "--zone-speed-kmh", "5.5", "--disabled")


def test_decode_now_ms_out_of_range_is_one_line(
    pki: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    frame_hex = _encode(capsys, pki)
    for now in ("9" * 400, "-1", str(2**48)):
        code, _, err = run(capsys, "beacon", "decode", frame_hex, *_trust(pki), "--now-ms", now)
        assert code == 2, err
        assert err.startswith("rfbump: error: --now-ms")
        assert len(err.strip().splitlines()) == 1
        assert len(err) < 300


def test_decode_reads_frames_from_a_file_and_from_stdin(
    pki: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    frame_hex = _encode(capsys, pki)
    cert_hex = p.load_certificate((pki / "rsu.cert").read_bytes()).to_bytes().hex()
    listing = pki / "frames.txt"
    listing.write_text(f"# heard at the toll gate\n{cert_hex}\n\n0x{frame_hex}\n")
    args = ["beacon", "decode", "--input", str(listing), "--trust", str(pki / "root.pub.pem")]
    code, out, err = run(capsys, *args, "--now-ms", str(T0_MS + 5), "--json")
    assert code == 0, err
    assert [f["type"] for f in json.loads(out)] == ["certificate", "beacon"]
    raw = pki / "frame.bin"
    raw.write_bytes(bytes.fromhex(frame_hex))
    code, out, err = run(capsys, "beacon", "decode", "--input", str(raw), "--json")
    assert code == 0, err
    assert json.loads(out)["fields"]["rsu_id"] == 7
    result = subprocess.run(
        [sys.executable, "-m", "rfbump", "beacon", "decode", "--input", "-", "--json"],
        input=frame_hex + "\n", capture_output=True, text=True, check=False, timeout=60,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["fields"]["seq"] == 1


def test_decode_of_a_frame_too_large_for_the_command_line_is_one_line_error(
    tmp_path: pathlib.Path,
) -> None:
    """A 1 MiB frame exceeds the OS argument limit; from a file it is refused by its length."""
    big = tmp_path / "big.bin"
    frame = bytes.fromhex((pathlib.Path(__file__).parents[1] / "golden" / "beacon_secured.hex")
                          .read_text().strip())  # fmt: skip
    big.write_bytes(frame + bytes(1024 * 1024))
    for path in (big, tmp_path / "big.hex"):
        if path.suffix == ".hex":
            path.write_text((frame + bytes(1024 * 1024)).hex() + "\n")
        result = subprocess.run(
            [sys.executable, "-m", "rfbump", "beacon", "decode", "--input", str(path)],
            capture_output=True, text=True, check=False, timeout=60,
        )  # fmt: skip
        assert result.returncode == 2, result.stderr
        assert "secured beacon: 1048697 bytes, expected exactly 121" in result.stderr
        assert "Traceback" not in result.stderr
        assert len(result.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("content", "words"),
    [
        (b"\xff\xfe\x00junk", "neither UTF-8 text"),
        (b"5242zz\n", "line 1: 'RBzz'"),
        (b"# only a comment\n", "no frame in the input"),
        (b'{"hex": "5242", "t_ms": 1e400}\n', "'t_ms' must be integer"),
        (b'{"hex": "5242", "rssi_dbm": NaN}\n', "'rssi_dbm' must be a number"),
        (b'{"hex": "5242", "extra": 1}\n', "unknown key(s) ['extra']"),
        (b"[" * 100_000 + b"\n", "is not a frame in hex"),
        (b"{" + b'"a":[' * 100_000 + b"\n", "not a radio-log record"),
    ],
)
def test_decode_input_errors_name_the_line(
    tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str], content: bytes, words: str
) -> None:
    path = tmp_path / "frames.log"
    path.write_bytes(content)
    code, _, err = run(capsys, "beacon", "decode", "--input", str(path))
    assert code == 2, err
    assert words.replace("'RBzz'", "") in err or words in err
    assert len(err.strip().splitlines()) == 1


def test_decode_input_that_is_a_directory_or_missing_is_one_line(
    tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for path, words in ((tmp_path, "Is a directory"), (tmp_path / "none", "No such file")):
        code, _, err = run(capsys, "beacon", "decode", "--input", str(path))
        assert code == 2
        assert words in err
        assert len(err.strip().splitlines()) == 1


def test_encode_settings_names_an_agent_config_for_what_it_is(
    tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = tmp_path / "rsu.toml"
    config.write_text('[rsu]\nrsu_id = 7\nsettings_file = "settings.toml"\n')
    code, _, err = run(capsys, "beacon", "encode", "--rsu-id", "7", "--seq", "1",
                       "--settings", str(config))  # fmt: skip
    assert code == 2
    assert "this is an RSU agent config" in err
    assert "settings_file is 'settings.toml'" in err


@pytest.mark.integration
def test_record_writes_a_radio_log_that_decode_verifies(
    tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Real processes: ``beacon record`` on a loopback UDP port, frames sent by a radio."""
    import signal
    import time

    from rfbump.backends.radio import open_radio
    from rfbump.server.pgcluster import free_port

    root, key = p.generate_private_key(), p.generate_private_key()
    (tmp_path / "root.pub.pem").write_bytes(p.public_key_to_pem(root))
    now_s = int(time.time())
    cert = p.issue_certificate(
        root, rsu_id=7, rsu_public_key=key, not_before_s=now_s - 60, not_after_s=now_s + 3600,
        permissions=p.Permissions(6.0, 20.0),
    )  # fmt: skip
    signer = p.Signer(key, cert)
    port = free_port()
    log = tmp_path / "frames.log"
    # Its stderr to a file (with faulthandler on, a recorder that hangs says where:
    # SIGABRT below), and SIGINT at its default, as in a terminal. A process inherits
    # an ignored SIGINT from its parent, and Python then installs no Ctrl-C handler:
    # in two fresh-clone CI runs the recorder sat in select() 60 s past SIGINT, as
    # such a process does (alone, the test passes in 3 s).
    err_path = tmp_path / "record.err"
    with err_path.open("w") as err_file:
        rec = subprocess.Popen(
            [sys.executable, "-m", "rfbump", "beacon", "record", "--port", str(port),
             "--out", str(log), "--duration-s", "120"],
            stderr=err_file, text=True, env={**os.environ, "PYTHONFAULTHANDLER": "1"},
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )  # fmt: skip
    radio = open_radio("udp", address="127.0.0.1", port=port, listen=False)

    def lines() -> list[dict[str, object]]:
        return [json.loads(x) for x in log.read_text().splitlines()] if log.exists() else []

    try:
        for _ in range(600):  # until the recorder listens: frames sent before are lost
            radio.send(signer.certificate_frame(), -60.0)
            time.sleep(0.1)
            if lines():
                break
        sent = []
        for seq in (1, 2):
            t = int(time.time() * 1000)
            beacon = p.Beacon(
                rsu_id=7,
                seq=seq,
                time_ms=t,
                zone_speed_kmh=6.0,
                zone_length_m=20.0,
                zone_offset_m=80.0,
                valid_until_ms=t + 60_000,
            )
            sent.append(p.encode_beacon(beacon, signer).hex())  # fmt: skip
            radio.send(bytes.fromhex(sent[-1]), -55.5)
        for _ in range(600):
            if [x["hex"] for x in lines()][-2:] == sent:
                break
            time.sleep(0.1)
        rec.send_signal(signal.SIGINT)
        try:
            code = rec.wait(60)
        except subprocess.TimeoutExpired:
            rec.send_signal(signal.SIGABRT)
            rec.wait(10)
            pytest.fail(f"the recorder did not stop on SIGINT:\n{err_path.read_text()[-4000:]}")
        assert code == 0, err_path.read_text()
    finally:
        radio.close()
        if rec.poll() is None:
            rec.kill()
    recorded = lines()
    assert [x["hex"] for x in recorded][-2:] == sent
    assert recorded[-1]["rssi_dbm"] == -55.5
    # Verified at each frame's own reception time (no --now-ms), as the IVU would have.
    code, out, err = run(capsys, "beacon", "decode", "--input", str(log),
                         "--trust", str(tmp_path / "root.pub.pem"), "--json")  # fmt: skip
    assert code == 0, err
    frames = json.loads(out) if len(recorded) > 1 else [json.loads(out)]
    assert [f["type"] for f in frames][-2:] == ["beacon", "beacon"]
    assert all(f["verified"] is True for f in frames)
    assert frames[-1]["received_ms"] == recorded[-1]["t_ms"]


def test_the_protocol_guide_command_line_runs_as_written(tmp_path: pathlib.Path) -> None:
    """docs/guide/protocol.md's shell block, run by bash in an empty folder, as a user would."""
    import os

    guide = pathlib.Path(__file__).resolve().parents[2] / "docs" / "guide" / "protocol.md"
    readme = guide.read_text()
    section = readme.split("<!-- section: protocol (issue 3) -->")[1].split("<!-- end section")[0]
    block = section.split("## Command line")[1].split("```sh\n")[1].split("```")[0]
    (tmp_path / "settings.toml").write_text("zone_speed_kmh = 8.0\n")
    env = {**os.environ, "PATH": f"{pathlib.Path(sys.executable).parent}:{os.environ['PATH']}"}
    result = subprocess.run(
        ["bash", "-euo", "pipefail", "-c", block],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout + result.stderr
    assert '"verified": true' in result.stdout
    assert "verified             yes" in result.stdout
    assert "COMPACT" in result.stderr
    assert "zone too far from the receiver" in result.stderr
    assert "\nrefused\n" in result.stdout


GEOMETRY_ARGS = (
    "--bearing-deg", "92.5",
    "--zone-lat-deg", "6.6546686", "--zone-lon-deg", "3.4043228",
    "--rsu-lat-deg", "6.6547", "--rsu-lon-deg", "3.4036",
    "--marker-distance-m", "150",
)  # fmt: skip


def _regional_pki(tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]) -> pathlib.Path:
    for name in ("root", "rsu"):
        assert run(capsys, "beacon", "keygen", "--out", str(tmp_path / f"{name}.pem"))[0] == 0
    code, out, err = run(
        capsys, "beacon", "issue-cert", "--root", str(tmp_path / "root.pem"),
        "--rsu-key", str(tmp_path / "rsu.pub.pem"), "--rsu-id", "7",
        "--not-before", "2027-01-01", "--days", "30", "--out", str(tmp_path / "rsu.cert"),
        "--region-lat-deg", "6.6547", "--region-lon-deg", "3.4036", "--region-radius-m", "2000",
        "--json",
    )  # fmt: skip
    assert code == 0, err
    assert json.loads(out)["region"] == {"lat_deg": 6.6547, "lon_deg": 3.4036, "radius_m": 2000.0}
    return tmp_path


def test_a_surveyed_beacon_is_signed_decoded_and_refused_far_from_its_zone(
    tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pki = _regional_pki(tmp_path, capsys)
    signed = ("--key", str(pki / "rsu.pem"), "--cert", str(pki / "rsu.cert"))
    args = ["beacon", "encode", "--rsu-id", "7", "--seq", "1", "--time-ms", str(T0_MS)]
    code, out, err = run(capsys, *args, *GEOMETRY_ARGS, *signed)
    assert code == 0, err
    frame_hex = out.strip()
    assert len(bytes.fromhex(frame_hex)) == p.SECURED_BEACON_BYTES == 121
    check = ["beacon", "decode", frame_hex, "--trust", str(pki / "root.pub.pem")]
    check += ["--cert", str(pki / "rsu.cert"), "--now-ms", str(T0_MS + 5)]
    code, out, err = run(capsys, *check, "--json", "--receiver-lat-deg", "6.655",
                         "--receiver-lon-deg", "3.403")  # fmt: skip
    assert code == 0, err
    fields = json.loads(out)["fields"]
    assert (fields["zone_lat_deg"], fields["zone_lon_deg"]) == (6.6546686, 3.4043228)
    assert fields["marker_distance_m"] == 150.0
    assert json.loads(out)["raw"]["zone_lat_raw"] == 66546686
    code, out, err = run(capsys, *check)
    assert "zone_lat_deg         6.6546686 deg" in out
    assert "(marker_raw = 1500)" in out
    # the same genuine frame, heard 516 km away (relayed or replayed), is refused
    code, out, err = run(capsys, *check, "--receiver-lat-deg", "9.0765",
                         "--receiver-lon-deg", "7.3986")  # fmt: skip
    assert code == 2
    assert err.startswith("rfbump: error: zone too far from the receiver")
    assert len(err.strip().splitlines()) == 1
    # a zone outside the certificate's region is not signed at all
    code, out, err = run(capsys, *args, *signed, "--bearing-deg", "92.5",
                         "--zone-lat-deg", "6.7", "--zone-lon-deg", "3.4")  # fmt: skip
    assert code == 2
    assert "--zone-lat-deg/--zone-lon-deg" in err
    assert "what this RSU's certificate permits" in err


def test_an_unsigned_beacon_with_geometry_comes_with_its_geometry_frame(
    capsys: pytest.CaptureFixture[str],
) -> None:
    args = ["beacon", "encode", "--rsu-id", "9", "--seq", "1", "--time-ms", str(T0_MS)]
    code, out, err = run(capsys, *args, *GEOMETRY_ARGS, "--json")
    assert code == 0, err
    info = json.loads(out)
    assert (info["bytes"], info["geometry"]["bytes"]) == (31, 29)
    beacon = p.decode_frame(bytes.fromhex(info["hex"]))
    geometry = p.decode_frame(bytes.fromhex(info["geometry"]["hex"]))
    assert isinstance(beacon, p.Beacon)
    assert not beacon.has_geometry
    assert isinstance(geometry, p.GeometryFrame)
    assert beacon.with_geometry(geometry).zone_lon_deg == 3.4043228
    code, out, _ = run(capsys, "beacon", "decode", info["geometry"]["hex"])
    assert code == 0
    assert out.startswith("geometry: 29 bytes, version 3")
    assert "time_mod_ms" in out
    marker = p.MarkerFrame(9, 150.0, 3, zone_speed_kmh=7.5, zone_length_m=25.5).to_bytes().hex()
    code, out, _ = run(capsys, "beacon", "decode", marker, "--json")
    got = json.loads(out)
    assert got["fields"] == {"rsu_id": 9, "distance_m": 150.0, "zone_speed_kmh": 7.5,
                             "zone_length_m": 25.5, "seq": 3}  # fmt: skip
    assert got["raw"] == {"distance_raw": 1500, "speed_raw": 15, "length_raw": 255}


@pytest.mark.parametrize(
    ("option", "value"),
    [
        ("--zone-lat-deg", "nan"),
        ("--zone-lat-deg", "inf"),
        ("--zone-lat-deg", "1e999"),
        ("--zone-lat-deg", "٦.٥"),  # Arabic-Indic digits: float() would take them
        ("--zone-lat-deg", "6.5\n"),
        ("--zone-lat-deg", " 6.5"),
        ("--zone-lat-deg", "6_5"),
        ("--zone-lat-deg", "91"),
        ("--zone-lon-deg", "-180"),
        ("--zone-lat-deg", "6.65466861"),
        ("--rsu-lat-deg", "9" * 5000),
        ("--marker-distance-m", "-1"),
        ("--zone-speed-kmh", "NaN"),
        ("--valid-for-s", "٦٠"),
        ("--max-zone-distance-m", "1001"),
    ],
)
def test_bad_numbers_are_one_line_naming_the_field(
    option: str, value: str, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["beacon", "encode", "--rsu-id", "9", "--seq", "1", "--time-ms", str(T0_MS)]
    code, out, err = run(capsys, *args, *GEOMETRY_ARGS, option, value)
    assert code == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("rfbump: error: ")
    assert option.lstrip("-").replace("-", "_") in lines[0].replace("-", "_")
    assert len(lines[0]) < 300


def test_a_zone_start_far_from_the_rsu_position_is_refused(
    capsys: pytest.CaptureFixture[str],
) -> None:
    args = ["beacon", "encode", "--rsu-id", "9", "--seq", "1", "--time-ms", str(T0_MS)]
    code, _, err = run(capsys, *args, *GEOMETRY_ARGS, "--max-zone-distance-m", "50")
    assert code == 2
    assert "--zone-lat-deg/--zone-lon-deg" in err
    assert "within 50 m of the RSU position" in err
    assert "80 m away" in err
    code, _, err = run(capsys, *args, *GEOMETRY_ARGS, "--zone-lat-deg", "6.67")
    assert code == 2
    assert "within 1000 m" in err


def test_issue_cert_refuses_a_partial_or_bad_region(
    pki: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    base = ["beacon", "issue-cert", "--root", str(pki / "root.pem"), "--rsu-id", "7",
            "--rsu-key", str(pki / "rsu.pub.pem"), "--out", str(pki / "r.cert")]  # fmt: skip
    for extra, words in (
        (["--region-lat-deg", "6.6"], "all three, or none"),
        (["--region-lat-deg", "6.6", "--region-lon-deg", "3.4", "--region-radius-m", "0"],
         "--region-radius-m"),
        (["--region-lat-deg", "nan", "--region-lon-deg", "3.4", "--region-radius-m", "10"],
         "--region-lat-deg"),
        (["--region-lat-deg", "6.6", "--region-lon-deg", "3.4", "--region-radius-m", "65536"],
         "--region-radius-m"),
    ):  # fmt: skip
        code, _, err = run(capsys, *base, *extra)
        assert code == 2, extra
        assert words in err
        assert len(err.strip().splitlines()) == 1
    assert not (pki / "r.cert").exists()
