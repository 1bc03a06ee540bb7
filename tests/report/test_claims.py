"""The claims table: computed values, statuses, and the reporting helpers."""

from __future__ import annotations

import pathlib

import pytest

from rfbump import paper
from rfbump.report.claims import compute_claims, table1
from rfbump.report.document import Document, write_csv


def test_every_claim_is_computed_once() -> None:
    claims = compute_claims()
    assert [c.id for c in claims] == [c.id for c in paper.CLAIMS]


def test_status_follows_tolerance() -> None:
    by_id = {c.id: c for c in compute_claims()}
    for c in by_id.values():
        spec = paper.claim(c.id)
        close = abs(c.computed_value - spec.paper_value) <= spec.tolerance
        assert c.status == ("match" if close else "differs")
    assert by_id["time_to_rsu_80kmh_s"].status == "differs"  # 18.00 vs 18.02
    assert "22.2" in by_id["time_to_rsu_80kmh_s"].explanation


def test_table1_is_400m_over_speed() -> None:
    rows = table1()
    assert [r[2] for r in rows] == pytest.approx([400 / (v / 3.6) for v, _, _ in rows])


def test_document_renders_both_formats(tmp_path: pathlib.Path) -> None:
    png = tmp_path / "x.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\nfake")
    doc = Document("T <&>")
    doc.heading("H")
    doc.para("a `code` b")
    doc.table(("k", "v"), [("a|b", 1.5)], highlight=[True])
    doc.figure(png, "cap")
    md, page = doc.write(tmp_path)
    text = md.read_text()
    assert "# T <&>" in text
    assert "a\\|b" in text
    assert "![cap](x.png)" in text
    html = page.read_text()
    assert "T &lt;&amp;&gt;" in html
    assert "<code>code</code>" in html
    assert 'class="differs"' in html
    assert "data:image/png;base64," in html


def test_write_csv(tmp_path: pathlib.Path) -> None:
    path = tmp_path / "sub" / "a.csv"
    write_csv(path, ("x", "y"), [(1, 2), (3, 4)])
    assert path.read_text() == "x,y\n1,2\n3,4\n"
    assert list(tmp_path.joinpath("sub").iterdir()) == [path]
