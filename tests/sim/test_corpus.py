"""The regression corpus: every traced drive, run against the controller of today."""

from __future__ import annotations

import pytest

from rfbump.sim.corpus import CORPUS_PATH, load_corpus, run_case

CASES = load_corpus()


def test_the_corpus_reads_and_covers_the_traced_items() -> None:
    assert CORPUS_PATH.exists()
    ids = {c.id for c in CASES}
    assert len(ids) == len(CASES) >= 15
    # Every case says where its drive was traced.
    assert all(c.traced for c in CASES)


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_a_traced_drive_holds(case) -> None:  # type: ignore[no-untyped-def]
    outcome = run_case(case)
    if case.known:
        # A case known to fail must still fail; once it holds, its `known` comes out.
        assert not outcome.holds, f"{case.id} holds now: remove its `known` ({case.known})"
        return
    assert outcome.holds, outcome.describe()
