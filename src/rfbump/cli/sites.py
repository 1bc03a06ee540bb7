"""``rfbump sites`` and ``rfbump survey``: draw held-out sites, survey a site."""

from __future__ import annotations

import pathlib
from typing import Annotated, Any

import typer

from rfbump.cli._common import print_json


def register(app: typer.Typer) -> None:
    """Add ``sites`` and ``survey`` to the ``rfbump`` command."""

    @app.command("sites")
    def sites_cmd(
        spec: Annotated[
            pathlib.Path | None,
            typer.Argument(help="Site spec (sites.toml); default: the shipped one."),
        ] = None,
        sites: Annotated[int, typer.Option("--sites", help="How many sites.")] = 5,
        first: Annotated[int, typer.Option("--first", help="Index of the first site.")] = 0,
        seed: Annotated[int, typer.Option("--seed", help="Seed that chooses the sites.")] = 1,
        out: Annotated[
            pathlib.Path | None, typer.Option("--out", help="Write each site's TOML files here.")
        ] = None,
        survey: Annotated[
            bool, typer.Option("--survey", help="Also survey each site (with --out).")
        ] = False,
        drives: Annotated[int, typer.Option("--drives", help="Survey drives.")] = 3,
        as_json: Annotated[bool, typer.Option("--json", help="Print as JSON.")] = False,
        positioning: Annotated[
            str | None,
            typer.Option("--positioning", help="The sites' positioning: rssi, marker, gnss."),
        ] = None,
    ) -> None:
        """Draw sites from a site spec: what each is like and how it drifted since its survey."""
        from rfbump.cli._common import check_range
        from rfbump.sim.sites import draw_sites, load_site_spec, with_positioning

        check_range("--sites", sites, 0, 100_000, low_open=False)
        check_range("--first", first, 0, 1e9, low_open=False)
        check_range("--seed", seed, 0, 2**63 - 1, low_open=False)
        check_range("--drives", drives, 1, 50, low_open=False)
        sp = with_positioning(load_site_spec(spec), positioning)
        drawn = draw_sites(sp, sites, seed, first=first)
        rows = []
        for s in drawn:
            row: dict[str, Any] = {
                "index": s.index,
                "name": s.name,
                "length_m": round(s.today.road_length_m, 1),
                "rsus": len(s.today.rsus),
                **s.traits,
                **{f"drift_{k}": round(v, 3) for k, v in s.drift.items()},
            }
            if out is not None:
                from rfbump.report.evaluation import write_site

                row["files"] = write_site(s, out, survey=survey, drives=drives)
            rows.append(row)
        if as_json:
            print_json(rows)
            return
        from rich.console import Console
        from rich.table import Table

        table = Table(title=f"rfbump sites: {sp.name}, seed {seed}")
        for col in ("index", "name", "rsus", "lanes", "surface", "pathloss", "fading"):
            table.add_column(col)
        table.add_column("drift since the survey")
        short = {"tx_power_lost_db": "dB lost", "aim_moved_deg": "deg aim", "rain": "rain",
                 "shadowing_changed": "shadow redrawn", "shadowing_scale": "x shadow"}  # fmt: skip
        for r in rows:
            drift = ", ".join(
                f"{v:.2g} {short[k[6:]]}" if k[6:] != "rain" else "rain"
                for k, v in r.items()
                if k.startswith("drift_") and v
            )
            table.add_row(*(str(r[c]) for c in ("index", "name", "rsus", "lanes", "surface",
                                                 "pathloss", "fading")), drift)  # fmt: skip
        Console().print(table)
        if out is not None:
            print(f"written to {out}")

    @app.command("survey")
    def survey_cmd(
        scenario_file: Annotated[
            str, typer.Option("--scenario-file", help="The site: a scenario TOML or shipped name.")
        ],
        out: Annotated[pathlib.Path, typer.Option("--out", help="The site table to write.")],
        drives: Annotated[int, typer.Option("--drives", help="Drives down every lane.")] = 3,
        seed: Annotated[int, typer.Option("--seed", help="Seed of the survey drives.")] = 0,
        speed_kmh: Annotated[
            float, typer.Option("--speed-kmh", help="The survey car's speed [km/h].")
        ] = 50.0,
        as_json: Annotated[bool, typer.Option("--json", help="Print the fit as JSON.")] = False,
    ) -> None:
        """Drive a site a few times and fit its site table from what the drives recorded."""
        from rfbump import scenarios
        from rfbump.cli._common import check_range
        from rfbump.report.document import write_text_atomic
        from rfbump.sim.survey import survey_mapping, survey_site
        from rfbump.sim.toml_out import dumps

        check_range("--drives", drives, 1, 50, low_open=False)
        check_range("--seed", seed, 0, 2**62, low_open=False)
        check_range("--speed-kmh", speed_kmh, 5, 130, low_open=False, unit="km/h")
        if out.is_dir():
            from rfbump.errors import ParameterError

            raise ParameterError("--out", str(out), "a file name (this is a directory)")
        sc = scenarios.load(scenario_file)
        sv = survey_site(sc, drives=drives, seed=seed, speed_kmh=speed_kmh)
        write_text_atomic(
            out,
            dumps(
                survey_mapping(sv),
                header=f"Site table of {sc.name}: {drives} drives at {speed_kmh:g} km/h, "
                f"seed {seed} (rfbump survey).",
            ),
        )
        rows = [
            {
                "rsu": r.geometry.rsu_id,
                "frames": r.frames,
                "rssi_1m_dbm": round(r.rssi_1m_dbm, 2),
                "exponent": round(r.exponent, 3),
                "fit_sigma_db": round(r.fit_sigma_db, 2),
                "shadow_db": round(r.shadow_db, 2),
                "fade_db": round(r.fade_db, 2),
                "decorrelation_m": round(r.decorrelation_m, 1),
                "peak_u_m": r.peak_u_m,
                "heard_from_m": round(r.range_m, 1),
            }
            for r in sv.rsus
        ]
        if as_json:
            print_json({"site": sv.site, "drives": drives, "out": str(out), "rsus": rows})
            return
        from rich.console import Console
        from rich.table import Table

        table = Table(title=f"rfbump survey: {sv.site}, {drives} drives")
        heads = ("RSU", "frames", "A [dBm]", "n", "fit sd", "shadow", "fading", "d_c [m]",
                 "peak [m]", "heard from")  # fmt: skip
        for col in heads:
            table.add_column(col, justify="right")
        for r in rows:
            table.add_row(*(f"{v:g}" if isinstance(v, float) else str(v) for v in r.values()))
        Console().print(table)
        print(f"site table: {out}")
