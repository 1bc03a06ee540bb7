"""``rfbump replay``: measured RSSI logs through the ranging estimators.

The estimators (:mod:`rfbump.ivu.ranging`): ``threshold``, the paper's -48 dBm
rule on its eq. (6) filter, kept as the reference; ``inversion``, the
log-distance model inverted per sample; ``fit``, this project's EKF. The FEUP
2019 data ship with rfbump (``rfbump/data/feup-2019``; A. Rodrigues et al.,
University of Porto, CC BY 4.0). See :mod:`rfbump.ivu.replay` for the method
(passes, two-fold calibration, error bands, direction at 1 s and 3 s) and
``docs/results/replay.md`` for the figures.
"""

from __future__ import annotations

import json
import pathlib
from typing import Annotated, Any

import typer

from rfbump.errors import DataError


def bundled_data_path() -> pathlib.Path:
    """Path of the bundled FEUP 2019 RSSI log."""
    return pathlib.Path(__file__).resolve().parents[1] / "data" / "feup-2019" / "rssi-log.csv"


def load_log(path: pathlib.Path) -> Any:
    """Read and parse an RSSI log file (raises :class:`DataError` naming the file)."""
    from rfbump.ivu.replay import parse_rssi_log

    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DataError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: cannot read ({exc})") from None
    return parse_rssi_log(text, source=str(path))


def _fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f}"


def _print_table(result: dict[str, Any]) -> None:
    print(
        f"estimator {result['estimator']}  pair {result['pair']}  "
        f"passes {result['passes']}  samples {result['samples']}  "
        f"clock offset {result['clock_offset_s']} s (per fold)"
    )
    print(f"  {'band [m]':<10}{'count':>7}{'median [m]':>12}{'p90 [m]':>10}")
    for b in result["bands"]:
        print(f"  {b['band']:<10}{b['count']:>7}{_fmt(b['median_m']):>12}{_fmt(b['p90_m']):>10}")
    d1, d3 = result["direction_accuracy_1s"], result["direction_accuracy_3s"]
    print(f"  direction right: {100 * d1:.1f} % at 1 s, {100 * d3:.1f} % at 3 s")


def register(app: typer.Typer) -> None:
    """Add the ``replay`` command."""

    @app.command("replay")
    def replay_cmd(
        file: Annotated[
            pathlib.Path | None,
            typer.Argument(
                help="RSSI log CSV (FEUP layout). The bundled one: "
                "src/rfbump/data/feup-2019/rssi-log.csv, or 'feup-2019'.",
                show_default=False,
            ),
        ] = None,
        pair: Annotated[
            str, typer.Option("--pair", help="sender:receiver pair in the file.")
        ] = "ap1:w2",
        estimator: Annotated[
            str,
            typer.Option(
                "--estimator",
                help="threshold (the paper's -48 dBm reference), inversion, fit, or 'all'.",
            ),
        ] = "fit",
        align: Annotated[
            bool,
            typer.Option(
                "--align/--no-align",
                help="Calibrate the RSSI-vs-GPS clock offset on the training passes.",
            ),
        ] = True,
        as_json: Annotated[bool, typer.Option("--json", help="Print the figures as JSON.")] = False,
        list_estimators: Annotated[
            bool, typer.Option("--list-estimators", help="Print the estimator names and exit.")
        ] = False,
    ) -> None:
        """Replay each pass of a measured RSSI log through a ranging estimator.

        Reports the ranging error by distance band and the direction accuracy
        at 1 s and 3 s lag; calibration is fitted on half of the passes and
        evaluated on the other half, then the halves swap.
        """
        from rfbump.ivu.ranging import ESTIMATOR_NAMES
        from rfbump.ivu.replay import replay

        if list_estimators:
            for name in ESTIMATOR_NAMES:
                print(name)
            return
        if file is None:
            raise typer.BadParameter("give the RSSI log FILE (or 'feup-2019')", param_hint="FILE")
        path = bundled_data_path() if str(file) == "feup-2019" else file
        names = list(ESTIMATOR_NAMES) if estimator == "all" else [estimator]
        log = load_log(path)
        results = [replay(log, pair, name, align=align).to_dict() for name in names]
        if as_json:
            print(json.dumps(results if estimator == "all" else results[0], indent=2))
            return
        for r in results:
            _print_table(r)
        if path.resolve() == bundled_data_path():
            print("data: FEUP 2019 Wi-Fi campaign, A. Rodrigues et al., U. Porto (CC BY 4.0)")
