"""``rfbump plan``: the site planner an engineer uses before installing an RSU."""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Any

import typer

from rfbump import paper
from rfbump.cli._common import check_range, print_json
from rfbump.cli.link_budget import (
    FreqOpt,
    JsonOpt,
    LinkDistOpt,
    OtherLossOpt,
    RxGainOpt,
    RxLossOpt,
    SensOpt,
    TxGainOpt,
    TxLossOpt,
    TxPowerOpt,
    build_params,
)

if TYPE_CHECKING:
    from rfbump.planner import MarkerPlan, SitePlan

MAX_PLAN_SPEED_KMH = 300.0


def _rows(plan: SitePlan) -> list[tuple[str, str]]:
    return [
        ("approach speed", f"{plan.speed_kmh:.0f} km/h"),
        ("bump (zone) speed", f"{plan.bump_speed_kmh:g} km/h"),
        ("deceleration demanded", f"{plan.decel_mps2:.2f} m/s^2"),
        ("friction limit mu*g", f"{plan.friction_decel_mps2:.2f} m/s^2"),
        ("braking distance to the bump speed", f"{plan.stopping_distance_m:.1f} m"),
        ("braking starts before the bump", f"{plan.braking_start_before_bump_m:.1f} m"),
        (
            f"trigger {plan.trigger_rssi_dbm:g} dBm reached before the RSU",
            f"{plan.trigger_distance_from_rsu_m:.1f} m",
        ),
        ("=> RSU stands before the bump", f"{plan.rsu_before_bump_m:.1f} m"),
        ("first reception before the RSU", f"{plan.first_reception_from_rsu_m:.0f} m"),
        ("time, first reception to braking point", f"{plan.time_to_braking_point_s:.1f} s"),
        ("RSSI acquisition needed", f"{plan.acquisition_s:g} s"),
        ("link range needed before the RSU", f"{plan.required_link_range_m:.0f} m"),
        ("maximum link range (margin 0)", f"{plan.max_range_m:.0f} m"),
        ("link margin at first reception", f"{plan.link_margin_first_reception_db:.1f} dB"),
    ]


def _print_plan(plan: SitePlan) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    table = Table(title=f"RSU site plan for {plan.speed_kmh:.0f} km/h")
    table.add_column("quantity")
    table.add_column(f"at {plan.decel_mps2:.1f} m/s^2", justify="right")
    alt = plan.comfortable_plan
    if alt is not None:
        table.add_column(f"comfortable, {alt.decel_mps2:.1f} m/s^2", justify="right")
        for (name, value), (_, alt_value) in zip(_rows(plan), _rows(alt), strict=True):
            table.add_row(name, value, alt_value)
    else:
        for name, value in _rows(plan):
            table.add_row(name, value)
    console.print(table)
    if plan.warnings:
        for w in plan.warnings:
            console.print(f"[bold yellow]warning:[/] {w}", highlight=False)
    else:
        console.print("no warnings: the plan is feasible and comfortable")
    if alt is not None and alt.warnings:
        for w in alt.warnings:
            console.print(f"[bold yellow]warning (comfortable plan):[/] {w}", highlight=False)


def _print_marker(plan: MarkerPlan) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title="Position marker (or the RSU, for its pass to be a fix)")
    table.add_column("quantity")
    table.add_column(f"at {plan.plan_decel_mps2:.1f} m/s^2", justify="right")
    for name, value in (
        (f"braking {plan.speed_kmh:.0f} -> {plan.zone_speed_kmh:g} km/h", plan.braking_m),
        (f"limiter lag {plan.lag_s:g} s", plan.lag_m),
        ("pass confirmed after it", plan.confirm_m),
        ("margin (the fix's and the odometer's spread)", plan.margin_m),
    ):
        table.add_row(name, f"{value:.1f} m")
    table.add_row(
        "=> marker stands before the zone, at least", f"{plan.marker_before_zone_m:.0f} m"
    )
    table.add_row(
        "   its group's lead (direction of travel), at least",
        f"{plan.lead_before_zone_m:.0f} m",
    )
    Console().print(table)


def register(app: typer.Typer) -> None:
    """Add ``plan`` to the ``rfbump`` command."""

    @app.command("plan")
    def plan_cmd(
        speed_kmh: Annotated[
            float, typer.Option("--speed-kmh", help="Design approach speed [km/h].")
        ] = paper.MAX_SPEED_KMH,
        mu: Annotated[
            float, typer.Option("--mu", help="Tyre-road friction coefficient, (0, 1.5].")
        ] = paper.MU,
        decel_mps2: Annotated[
            float | None,
            typer.Option(
                "--decel-mps2", help="Deceleration the limiter demands [m/s^2]; default mu*g."
            ),
        ] = None,
        bump_speed_kmh: Annotated[
            float, typer.Option("--bump-speed-kmh", help="Speed at the bump site [km/h].")
        ] = paper.BUMP_SPEED_KMH,
        trigger_rssi_dbm: Annotated[
            float, typer.Option("--trigger-rssi-dbm", help="RSSI that starts braking [dBm].")
        ] = paper.REFERENCE_RSSI_DBM,
        acquisition_s: Annotated[
            float, typer.Option("--acquisition-s", help="RSSI acquisition time [s].")
        ] = paper.RSSI_ACQUISITION_S,
        distance_m: LinkDistOpt = paper.MIN_LINK_RANGE_M,
        freq_hz: FreqOpt = paper.FREQ_HZ,
        tx_power_dbm: TxPowerOpt = paper.TX_POWER_DBM,
        tx_gain_dbi: TxGainOpt = paper.TX_ANTENNA_GAIN_DBI,
        tx_cable_loss_db: TxLossOpt = paper.TX_LOSS_DB,
        rx_gain_dbi: RxGainOpt = paper.RX_ANTENNA_GAIN_DBI,
        rx_cable_loss_db: RxLossOpt = paper.RX_LOSS_DB,
        other_losses_db: OtherLossOpt = paper.MISC_LOSS_DB,
        rx_sensitivity_dbm: SensOpt = paper.RX_SENSITIVITY_DBM,
        as_json: JsonOpt = False,
    ) -> None:
        """Plan an RSU site: braking distance, trigger point, RSU and marker positions, warnings.

        Warns when the link is too short, the RSSI acquisition time does not fit,
        the deceleration exceeds the tyre-road friction or a comfortable 3.4 m/s^2
        (then the plan at the comfortable deceleration is shown beside it).
        """
        from rfbump.planner import plan_marker, plan_site
        from rfbump.units import kmh_to_mps

        check_range("--speed-kmh", speed_kmh, 0.0, MAX_PLAN_SPEED_KMH, unit="km/h")
        check_range("--mu", mu, 0.0, 1.5)
        check_range(
            "--bump-speed-kmh",
            bump_speed_kmh,
            0.0,
            speed_kmh,
            unit=f"km/h (at most --speed-kmh = {speed_kmh:g})",
        )
        if decel_mps2 is not None:
            check_range("--decel-mps2", decel_mps2, 0.0, 100.0, unit="m/s^2")
        check_range("--trigger-rssi-dbm", trigger_rssi_dbm, -150.0, 30.0, low_open=False)
        check_range("--acquisition-s", acquisition_s, 0.0, 600.0, low_open=False, unit="s")
        params = build_params(
            freq_hz,
            tx_power_dbm,
            tx_gain_dbi,
            tx_cable_loss_db,
            rx_gain_dbi,
            rx_cable_loss_db,
            other_losses_db,
            rx_sensitivity_dbm,
            distance_m,
        )
        plan = plan_site(
            kmh_to_mps(speed_kmh),
            mu=mu,
            decel_mps2=decel_mps2,
            bump_speed_mps=kmh_to_mps(bump_speed_kmh),
            trigger_rssi_dbm=trigger_rssi_dbm,
            acquisition_s=acquisition_s,
            params=params,
        )
        marker = plan_marker(
            kmh_to_mps(speed_kmh),
            zone_speed_mps=kmh_to_mps(bump_speed_kmh),
            plan_decel_mps2=min(paper.COMFORT_DECEL_MPS2, plan.friction_decel_mps2),
        )
        if as_json:
            data: dict[str, Any] = plan.to_dict()
            data["marker"] = marker.to_dict()
            print_json(data)
            return
        _print_plan(plan)
        _print_marker(marker)
