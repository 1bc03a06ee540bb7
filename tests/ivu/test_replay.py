"""Replay of the FEUP 2019 measurements (real data, bundled with its license)."""

from __future__ import annotations

import json
import pathlib

import numpy as np
import pytest

from rfbump import paper
from rfbump.cli.main import main
from rfbump.cli.replay import bundled_data_path, load_log
from rfbump.errors import DataError
from rfbump.ivu.replay import (
    BANDS_M,
    RssiLog,
    calibrate_passes,
    extract_passes,
    folds,
    parse_rssi_log,
    replay,
)

DATA = bundled_data_path()
#: The small real log: ap1:w2's first ten minutes (600 rows, ten passes).
SMALL_UNTIL_S = 1548779607


@pytest.fixture(scope="module")
def log():  # type: ignore[no-untyped-def]
    return load_log(DATA)


def _small_text() -> str:
    lines = DATA.read_text(encoding="utf-8").splitlines()
    keep = [
        row
        for row in lines[1:]
        if row.startswith("ap1,w2,") and int(row.split(",")[2]) < SMALL_UNTIL_S
    ]
    return "\n".join([lines[0], *keep]) + "\n"


@pytest.fixture(scope="module")
def small() -> RssiLog:
    return parse_rssi_log(_small_text())


def _figures(result: dict) -> tuple:  # type: ignore[type-arg]
    bands = tuple((b["count"], b["median_m"], b["p90_m"]) for b in result["bands"])
    return (
        result["passes"],
        result["samples"],
        result["clock_offset_s"],
        result["direction_accuracy_1s"],
        result["direction_accuracy_3s"],
        bands,
    )


# The small log's figures, as the estimators gave them before they moved out of
# the legacy kernel (commit bcc6321) and after: (passes, samples, clock offset
# per fold [s], direction right at 1 s and 3 s, and (count, median, p90) of the
# error [m] per band 0-20, 20-40, 40-60, 60-100, 100-200 m).
NONE = (0, None, None)
SMALL_FIGURES = {
    "threshold": (
        10, 235, [-3.0, -3.0], 0.8625, 0.918,
        ((20, 2.23, 3.11), NONE, NONE, NONE, NONE),
    ),
    "inversion": (
        10, 235, [-3.0, -3.0], 0.8625, 0.918,
        ((65, 3.14, 8.47), (51, 7.33, 15.51), (50, 19.07, 83.63), (66, 36.22, 350.49),
         (3, 282.37, 683.35)),
    ),
    "fit": (
        10, 235, [-3.0, -3.0], 0.8812, 0.8907,
        ((65, 3.74, 12.51), (51, 7.34, 49.08), (50, 8.74, 161.8), (66, 13.27, 346.7),
         (3, 278.4, 682.56)),
    ),
}  # fmt: skip


@pytest.mark.parametrize("estimator", sorted(SMALL_FIGURES))
def test_small_real_log_figures_are_those_of_before_the_move(small, estimator) -> None:  # type: ignore[no-untyped-def]
    assert _figures(replay(small, "ap1:w2", estimator).to_dict()) == SMALL_FIGURES[estimator]


def test_small_real_log_threshold_counts_by_hand(small) -> None:  # type: ignore[no-untyped-def]
    # Without clock alignment every pass is scored once, as it is. By hand: the
    # 3-tap mean of each pass's RSSI, and how many of its samples reach -48 dBm
    # where the GPS puts the client within 200 m; each such sample is scored at
    # the reference distance of the model calibrated on the other fold.
    passes, tracks = extract_passes(small, "ap1:w2")
    errors: list[list[float]] = [[] for _ in BANDS_M]
    for train, test in folds(len(passes)):
        train_p, train_t = [passes[i] for i in train], [tracks[i] for i in train]
        cal, _ = calibrate_passes(train_p, train_t, align=False)
        a, n = cal.model.rssi_1m_dbm, cal.model.exponent
        d_ref = 10.0 ** ((a - paper.REFERENCE_RSSI_DBM) / (10.0 * n))
        for i in test:
            r = passes[i].rssi_dbm
            fir = np.array([r[max(0, k - 2) : k + 1].mean() for k in range(r.size)])
            for d in passes[i].dist_m[fir >= paper.REFERENCE_RSSI_DBM]:
                for j, (lo, hi) in enumerate(BANDS_M):
                    if lo <= d < hi:
                        errors[j].append(abs(d_ref - d))
    got = replay(small, "ap1:w2", "threshold", align=False)
    assert [b["count"] for b in got.bands] == [len(e) for e in errors] == [12, 8, 0, 0, 0]
    for band, e in zip(got.bands[:2], errors[:2], strict=True):
        assert band["median_m"] == pytest.approx(np.median(e), abs=0.005)
        assert band["p90_m"] == pytest.approx(np.percentile(e, 90), abs=0.005)


def test_threshold_and_inversion_share_the_papers_trend_call(small) -> None:  # type: ignore[no-untyped-def]
    thr = replay(small, "ap1:w2", "threshold")
    inv = replay(small, "ap1:w2", "inversion")
    assert (thr.direction_accuracy_1s, thr.direction_accuracy_3s) == (
        inv.direction_accuracy_1s,
        inv.direction_accuracy_3s,
    )
    # inversion gives a distance for every sample, threshold only at -48 dBm and above.
    assert sum(b["count"] for b in thr.bands) < sum(b["count"] for b in inv.bands)
    fit = replay(small, "ap1:w2", "fit")
    assert [b["count"] for b in fit.bands] == [b["count"] for b in inv.bands]


def test_cli_on_the_small_log_prints_the_threshold_figures(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    f = tmp_path / "small.csv"
    f.write_text(_small_text(), encoding="utf-8")
    assert _run(["replay", str(f), "--estimator", "threshold", "--json"]) == 0
    assert _figures(json.loads(capsys.readouterr().out)) == SMALL_FIGURES["threshold"]


def test_data_ships_with_license_and_credit() -> None:
    folder = DATA.parent
    assert "Attribution 4.0" in (folder / "LICENSE.md").read_text(encoding="utf-8")
    assert "Rodrigues" in (folder / "README.md").read_text(encoding="utf-8")


def test_folds_never_share_a_pass() -> None:
    for train, test in folds(41):
        assert set(train).isdisjoint(test)
        assert sorted(train + test) == list(range(41))


def test_passes_are_monotone_runs_past_the_access_point(log) -> None:  # type: ignore[no-untyped-def]
    passes, _ = extract_passes(log, "ap1:w2")
    assert len(passes) >= 20
    assert all(len(p) >= 8 for p in passes)
    assert all((p.odometer_m[1:] >= p.odometer_m[:-1]).all() for p in passes)


def test_fit_beats_per_sample_inversion_and_the_trend(log) -> None:  # type: ignore[no-untyped-def]
    inv = replay(log, "ap1:w2", "inversion", align=False)
    fit = replay(log, "ap1:w2", "fit", align=False)
    med = {b["band"]: b["median_m"] for b in fit.bands}
    med_inv = {b["band"]: b["median_m"] for b in inv.bands}
    assert med["60-100"] < 0.6 * med_inv["60-100"]
    assert med["20-40"] < med_inv["20-40"]
    assert fit.direction_accuracy_3s >= 0.9 > inv.direction_accuracy_1s


def _run(args: list[str]) -> int:
    try:
        main(args)
    except SystemExit as exc:
        return int(exc.code or 0)
    return 0


def test_cli_json_keys_and_list(capsys) -> None:  # type: ignore[no-untyped-def]
    assert (
        _run(["replay", str(DATA), "--pair", "ap2:m1", "--estimator", "inversion", "--json"]) == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert {"estimator", "bands", "direction_accuracy_1s", "direction_accuracy_3s"} <= set(out)
    assert [b["band"] for b in out["bands"]] == ["0-20", "20-40", "40-60", "60-100", "100-200"]
    assert set(out["bands"][0]) == {"band", "count", "median_m", "p90_m"}
    assert _run(["replay", "--list-estimators"]) == 0
    assert capsys.readouterr().out.split() == ["threshold", "inversion", "fit"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--pair", "ap9:zz"], "ap9:zz"),
        (["--estimator", "psychic"], "estimator"),
    ],
)
def test_cli_bad_input_is_one_line_and_exit_2(capsys, args, message) -> None:  # type: ignore[no-untyped-def]
    assert _run(["replay", str(DATA), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert message in err[0]


def test_missing_columns_are_a_data_error(tmp_path: pathlib.Path) -> None:
    bad = tmp_path / "x.csv"
    bad.write_text("senderId,receiverId\nap1,w2\n", encoding="utf-8")
    with pytest.raises(DataError, match="missing column"):
        load_log(bad)
    with pytest.raises(DataError, match="no data rows"):
        parse_rssi_log(DATA.read_text(encoding="utf-8").splitlines()[0] + "\n")
