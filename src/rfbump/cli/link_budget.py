"""``rfbump link-budget``: the paper's eq. (3)-(5) at one distance, Table II overridable."""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated

import typer

from rfbump import paper
from rfbump.cli._common import check_range, print_json

if TYPE_CHECKING:
    from rfbump.radio.link_budget import LinkBudgetParams

# Table II options, shared with `rfbump plan` (defaults: the paper's Table II).
FreqOpt = Annotated[float, typer.Option("--freq-hz", help="Carrier frequency [Hz].")]
TxPowerOpt = Annotated[float, typer.Option("--tx-power-dbm", help="RSU transmit power [dBm].")]
TxGainOpt = Annotated[float, typer.Option("--tx-gain-dbi", help="RSU antenna gain [dBi].")]
TxLossOpt = Annotated[
    float, typer.Option("--tx-cable-loss-db", help="Transmitter loss L_tx [dB] (Table II: 5).")
]
RxGainOpt = Annotated[float, typer.Option("--rx-gain-dbi", help="IVU antenna gain [dBi].")]
RxLossOpt = Annotated[
    float, typer.Option("--rx-cable-loss-db", help="Receiver loss L_rx [dB] (Table II: 5).")
]
OtherLossOpt = Annotated[
    float, typer.Option("--other-losses-db", help="Miscellaneous loss L_M [dB] (Table II: 5).")
]
SensOpt = Annotated[
    float, typer.Option("--rx-sensitivity-dbm", help="IVU receive sensitivity [dBm].")
]
LinkDistOpt = Annotated[
    float,
    typer.Option("--distance-m", help="Distance from the RSU (design first reception) [m]."),
]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print the figures as JSON.")]

# Map option name -> LinkBudgetParams field, for errors that name the option.
_OPTION_OF_FIELD = {
    "freq_hz": "--freq-hz",
    "tx_power_dbm": "--tx-power-dbm",
    "tx_antenna_gain_dbi": "--tx-gain-dbi",
    "tx_cable_loss_db": "--tx-cable-loss-db",
    "rx_antenna_gain_dbi": "--rx-gain-dbi",
    "rx_cable_loss_db": "--rx-cable-loss-db",
    "other_losses_db": "--other-losses-db",
    "rx_sensitivity_dbm": "--rx-sensitivity-dbm",
    "link_distance_m": "--distance-m",
}


def build_params(
    freq_hz: float,
    tx_power_dbm: float,
    tx_gain_dbi: float,
    tx_cable_loss_db: float,
    rx_gain_dbi: float,
    rx_cable_loss_db: float,
    other_losses_db: float,
    rx_sensitivity_dbm: float,
    distance_m: float,
) -> LinkBudgetParams:
    """Build a validated ``LinkBudgetParams``; errors name the CLI option."""
    from rfbump.errors import ParameterError
    from rfbump.radio.link_budget import LinkBudgetParams

    check_range("--distance-m", distance_m, 0.0, unit="m")
    try:
        return LinkBudgetParams(
            freq_hz=freq_hz,
            tx_power_dbm=tx_power_dbm,
            tx_antenna_gain_dbi=tx_gain_dbi,
            tx_cable_loss_db=tx_cable_loss_db,
            rx_antenna_gain_dbi=rx_gain_dbi,
            rx_cable_loss_db=rx_cable_loss_db,
            other_losses_db=other_losses_db,
            rx_sensitivity_dbm=rx_sensitivity_dbm,
            link_distance_m=distance_m,
        )
    except ParameterError as exc:
        option = _OPTION_OF_FIELD.get(exc.name, exc.name)
        raise ParameterError(option, exc.value, exc.allowed) from exc


def register(app: typer.Typer) -> None:
    """Add ``link-budget`` to the ``rfbump`` command."""

    @app.command("link-budget")
    def link_budget_cmd(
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
        """Free-space loss, received power, link margin and maximum range (eq. 3-5).

        Defaults are the paper's Table II (units corrected, see rfbump.paper).
        """
        from rfbump.radio import link_budget as lb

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
        result = {
            "distance_m": distance_m,
            "freq_hz": params.freq_hz,
            "eirp_dbm": params.eirp_dbm,
            "fspl_db": lb.fspl_db(distance_m, params.freq_hz),
            "rx_power_dbm": lb.rx_power_dbm(distance_m, params),
            "link_margin_db": lb.link_margin_db(distance_m, params),
            "max_range_m": lb.max_range_m(params),
            "params": params.to_dict(),
        }
        if as_json:
            print_json(result)
            return
        from rich.console import Console
        from rich.table import Table

        table = Table(title=f"Link budget at {distance_m:g} m, {params.freq_hz / 1e9:g} GHz")
        table.add_column("quantity")
        table.add_column("value", justify="right")
        table.add_column("equation")
        table.add_row("EIRP", f"{params.eirp_dbm:.1f} dBm", "P_tx + G_tx - L_tx")
        table.add_row("free-space path loss", f"{result['fspl_db']:.2f} dB", "eq. (3)")
        table.add_row("received power", f"{result['rx_power_dbm']:.2f} dBm", "eq. (4)")
        table.add_row("link margin", f"{result['link_margin_db']:.2f} dB", "eq. (5)")
        table.add_row("maximum range (margin 0)", f"{result['max_range_m']:.0f} m", "")
        Console().print(table)
