"""The seed paper's parameters and published numeric claims, in one place.

Seed paper: O. A. Agbolade, "Radio Frequency Speed Bumps for Near-Zero Speed
Zone Control in Nigeria". Every number the rest of rfbump takes from the paper
is defined here (and in defaults built from it), never as a literal elsewhere.

Provenance
----------
Every value below was checked against the paper's text (its equations,
Tables I-III and figure captions; the figures themselves were not
available). Sources cite the paper's section (III: model parameters, III.A:
RSU, III.B: link budget, III.C: IVU, IV: results, V: conclusion), equation,
table or figure. A value is **stated** when the paper prints it, and
**reconstructed** when it is only implied by other printed values (the note
says how).

Slips in the paper, recorded rather than repeated
-------------------------------------------------
* Table II prints units that do not fit the quantities: the transmit antenna
  gain as "15 dBm" (a gain: 15 dBi), the transmitter loss as "5 dBi" (a loss:
  5 dB) and the receiver loss as "5 dBm" (5 dB). It lists the free-space loss
  as "-92.1 dB" (a loss of 92.1 dB, subtracted in eq. (4)).
* Eq. (1) is written with :math:`\\mu g`, and the text describes g itself as
  the deceleration (10 m/s^2); the abstract and Section III.C also give
  10 m/s^2 as the braking rate. With :math:`\\mu = 0.7` eq. (1) decelerates at
  7 m/s^2 (which is what gives its 80 m); ``rfbump reproduce`` reports both
  readings.
* Table III gives the near-zero "duration" in metres (20 m): it is the zone
  length.
* Section IV places the end of Fig. 7's braking at 80 "km": the figure's
  axis is in metres (80 m).
* Table I's 18.02 s and 12.01 s come from speeds rounded to 22.2 and 33.3 m/s
  (400 m over exactly 80 and 120 km/h is 18.00 s and 12.00 s).
* Section III.C closes the receiver's switch at an RSSI at or *below*
  -48 dBm, which read literally holds from first reception 400 m out; the
  level is read as reached from below (``rfbump.ivu.ranging``,
  ``rfbump.report.claims``).
* Section II speaks of roads where speed should not exceed 40 miles/h,
  Section V of 60 km/h; neither enters the model.

Stated but not checkable here: the 0.93 correlation with the measured data
set the paper cites and its 10 m maximum ranging error (Section IV); the data
set is not available to the project.

Equations of the paper (numbers as in the paper)
------------------------------------------------
(1) stopping distance :math:`s = u^2 / (2 \\mu g)`
(2) speed after braking over :math:`s`: :math:`v = \\sqrt{u^2 - 2 \\mu g s}`
(3) free-space path loss :math:`L_{fs} = 20\\log_{10}(4 \\pi d f / c)`
(4) link budget :math:`P_{rx} = P_{tx} + G_{tx} - L_{tx} - L_{fs} - L_{M} + G_{rx} - L_{rx}`
(5) link margin :math:`M = P_{rx} - S_{rx}`
(6) the IVU's moving-average FIR filter of order 2 (3 taps)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

# --- where a value comes from --------------------------------------------------


@dataclass(frozen=True)
class PaperValue:
    """One parameter of the paper, with its provenance.

    Attributes
    ----------
    name
        The constant's name in this module.
    value
        The value in the unit given (SI or the paper's own unit, e.g. km/h).
    unit
        Unit in plain text (``"dBm"``, ``"km/h"``, ``"m"``).
    source
        Where the paper gives it: ``"Table II"``, ``"eq. (1)"``, ``"Fig. 7"``,
        ``"text (operation protocol)"``.
    reconstructed
        True when the paper does not give the value directly and it was derived
        from the paper's stated results (see ``note``).
    note
        How a reconstructed value was derived, or a remark.
    """

    name: str
    value: float
    unit: str
    source: str
    reconstructed: bool = False
    note: str = ""


@dataclass(frozen=True)
class PaperClaim:
    """One numeric claim the paper makes, to be checked by ``rfbump reproduce``.

    Attributes
    ----------
    id
        Stable identifier (used in ``claims.json`` / ``claims.csv``).
    paper_value
        The value as the paper prints it.
    unit
        Unit in plain text.
    source
        Where the paper makes the claim.
    description
        What the claim says, in words.
    tolerance
        Largest difference still counted as a match: half a unit of the last
        digit the paper prints (its rounding), unless stated otherwise.
    reconstructed
        True when the paper's value is not printed as such but implied by other
        printed values (see ``note``).
    note
        Remark on how the value was read or reconstructed.
    """

    id: str
    paper_value: float
    unit: str
    source: str
    description: str
    tolerance: float
    reconstructed: bool = False
    note: str = ""


# --- the parameters --------------------------------------------------------------

# Physical constant (not from the paper): speed of light in vacuum, exact (SI).
SPEED_OF_LIGHT_MPS: Final = 299_792_458.0

# Radio: Table II (Section IV) and Section III.A. Table II's units are
# corrected here (see the module docstring): gains in dBi, losses in dB.
FREQ_HZ: Final = 2.4e9
TX_POWER_DBM: Final = 10.0
TX_ANTENNA_GAIN_DBI: Final = 15.0
TX_BEAMWIDTH_DEG: Final = 20.0
TX_LOSS_DB: Final = 5.0
FSPL_400M_DB: Final = 92.1
MISC_LOSS_DB: Final = 5.0
RX_ANTENNA_GAIN_DBI: Final = 8.0
RX_LOSS_DB: Final = 5.0
RX_SENSITIVITY_DBM: Final = -90.0
MIN_LINK_RANGE_M: Final = 400.0

# Derived from Table II (not a row of it): everything of eq. (4) on the link
# besides the transmit power, the transmit antenna gain and the path loss,
# i.e. L_tx + L_M + L_rx - G_rx = 5 + 5 + 5 - 8 = 7 dB. The simulator's
# channel (rfbump.radio.channel) lumps the fixed terms of Table II into this
# one figure; it gives the same received power as the table's split.
TABLE2_NET_LOSSES_DB: Final = TX_LOSS_DB + MISC_LOSS_DB + RX_LOSS_DB - RX_ANTENNA_GAIN_DBI

# Not from the paper: the simulator's extra per-RSU feeder loss on top of
# TABLE2_NET_LOSSES_DB, 0 dB. The old name survives only because
# rfbump.sim.scenario reads it as the default of a scenario's tx_loss_db; it
# is not Table II's transmitter loss (that is TX_LOSS_DB).
TX_CABLE_LOSS_DB: Final = 0.0

# Vehicle and road: eq. (1), (2), Fig. 7 and the text.
MAX_SPEED_KMH: Final = 120.0
MU: Final = 0.7
G_MPS2: Final = 10.0
BUMP_SPEED_KMH: Final = 6.0
BUMP_SPEED_MAX_KMH: Final = 12.0
ZONE_LENGTH_M: Final = 20.0
RSU_BEFORE_BUMP_M: Final = 80.0
FALLBACK_ZONE_SPEED_KMH: Final = 6.0
FALLBACK_ZONE_LENGTH_M: Final = 20.0

# IVU: operation protocol and eq. (6).
RSU_AVG_RSSI_DBM: Final = -40.03
REFERENCE_RSSI_DBM: Final = -48.0
RSSI_ACQUISITION_S: Final = 10.0
FIR_ORDER: Final = 2
FIR_TAPS: Final = FIR_ORDER + 1

# Not from the paper: the usual comfortable deceleration used in highway
# geometric design (AASHTO "A Policy on Geometric Design of Highways and
# Streets", 3.4 m/s^2 for stopping sight distance). `rfbump plan` compares the
# demanded deceleration against it.
COMFORT_DECEL_MPS2: Final = 3.4

# Table I of the paper: approach speeds [km/h] and times [s] from first
# reception at 400 m to the RSU.
TABLE1_SPEEDS_KMH: Final = (80.0, 100.0, 120.0)
TABLE1_TIMES_S: Final = (18.02, 14.40, 12.01)

PARAMETERS: Final[tuple[PaperValue, ...]] = (
    PaperValue("FREQ_HZ", FREQ_HZ, "Hz", "Table II; III.A (2.4 GHz ISM band)"),
    PaperValue("TX_POWER_DBM", TX_POWER_DBM, "dBm", "Table II"),
    PaperValue(
        "TX_ANTENNA_GAIN_DBI",
        TX_ANTENNA_GAIN_DBI,
        "dBi",
        "Table II (yagi, III.A)",
        note='Table II prints "15 dBm" for this gain',
    ),
    PaperValue("TX_BEAMWIDTH_DEG", TX_BEAMWIDTH_DEG, "deg", "III.A (yagi beam width)"),
    PaperValue(
        "TX_LOSS_DB",
        TX_LOSS_DB,
        "dB",
        "Table II (losses from transmitter)",
        note='Table II prints "5 dBi" for this loss',
    ),
    PaperValue(
        "FSPL_400M_DB",
        FSPL_400M_DB,
        "dB",
        "Table II (free space loss at 400 m), eq. (3)",
        note='Table II prints "-92.1 dB"; eq. (3) gives 92.09 dB',
    ),
    PaperValue("MISC_LOSS_DB", MISC_LOSS_DB, "dB", "Table II (miscellaneous loss, L_M)"),
    PaperValue("RX_ANTENNA_GAIN_DBI", RX_ANTENNA_GAIN_DBI, "dBi", "Table II"),
    PaperValue(
        "RX_LOSS_DB",
        RX_LOSS_DB,
        "dB",
        "Table II (losses from receiver)",
        note='Table II prints "5 dBm" for this loss',
    ),
    PaperValue("RX_SENSITIVITY_DBM", RX_SENSITIVITY_DBM, "dBm", "Table II"),
    PaperValue("MIN_LINK_RANGE_M", MIN_LINK_RANGE_M, "m", "III.B (minimum link range), Table I"),
    PaperValue("MAX_SPEED_KMH", MAX_SPEED_KMH, "km/h", "III (FRSC speed ceiling), III.C, Fig. 7"),
    PaperValue("MU", MU, "1", "III, eq. (1), (2) (tyre-road friction)"),
    PaperValue("G_MPS2", G_MPS2, "m/s^2", "III, eq. (1), (2) (called the deceleration rate)"),
    PaperValue("BUMP_SPEED_KMH", BUMP_SPEED_KMH, "km/h", "III (walking speed), Table III"),
    PaperValue("BUMP_SPEED_MAX_KMH", BUMP_SPEED_MAX_KMH, "km/h", "III (jogging speed ceiling)"),
    PaperValue("ZONE_LENGTH_M", ZONE_LENGTH_M, "m", "Table III (printed as a duration of 20 m)"),
    PaperValue("RSU_BEFORE_BUMP_M", RSU_BEFORE_BUMP_M, "m", "III, Fig. 1, V (RSU placement)"),
    PaperValue(
        "FALLBACK_ZONE_SPEED_KMH", FALLBACK_ZONE_SPEED_KMH, "km/h", "III.C (undecoded payload)"
    ),
    PaperValue("FALLBACK_ZONE_LENGTH_M", FALLBACK_ZONE_LENGTH_M, "m", "III.C (undecoded payload)"),
    PaperValue(
        "RSU_AVG_RSSI_DBM", RSU_AVG_RSSI_DBM, "dBm", "III.C, IV, Fig. 5 (average RSSI at the RSU)"
    ),
    PaperValue("REFERENCE_RSSI_DBM", REFERENCE_RSSI_DBM, "dBm", "III.C, IV (reference point)"),
    PaperValue("RSSI_ACQUISITION_S", RSSI_ACQUISITION_S, "s", "III.C, Fig. 4 (operation protocol)"),
    PaperValue("FIR_ORDER", float(FIR_ORDER), "1", "III.C, eq. (6) (3-tap moving average)"),
    PaperValue(
        "COMFORT_DECEL_MPS2",
        COMFORT_DECEL_MPS2,
        "m/s^2",
        "not the paper: AASHTO Green Book stopping-sight-distance deceleration",
    ),
)

# --- the claims ------------------------------------------------------------------

CLAIMS: Final[tuple[PaperClaim, ...]] = (
    PaperClaim(
        "stopping_distance_120kmh_m",
        80.0,
        "m",
        "eq. (1), Fig. 7",
        "stopping distance from 120 km/h (RSU placed 80 m before the bump)",
        1.0,
        note="the paper gives a round 80 m; within 1 m counts as a match",
    ),
    PaperClaim(
        "effective_decel_mps2",
        10.0,
        "m/s^2",
        "abstract, I, III, eq. (1), (2)",
        "deceleration used for braking (the paper writes it with g = 10 m/s^2)",
        0.05,
        note="the text brakes at 10 m/s^2; eq. (1) with mu = 0.7 decelerates at 7 m/s^2",
    ),
    PaperClaim(
        "fspl_400m_db",
        92.1,
        "dB",
        "eq. (3), Table II (printed as -92.1 dB)",
        "free-space path loss at 400 m and 2.4 GHz",
        0.05,
    ),
    PaperClaim(
        "rx_power_400m_dbm",
        -74.1,
        "dBm",
        "eq. (4), Table II",
        "received power at the IVU at 400 m",
        0.05,
        reconstructed=True,
        note=(
            "the paper prints no total; it is the sum of Table II's rows, "
            "10 + 15 - 5 - 92.1 - 5 + 8 - 5 = -74.1 dBm"
        ),
    ),
    PaperClaim(
        "link_margin_400m_db",
        16.0,
        "dB",
        "IV, eq. (5), Table II, Fig. 6",
        "link margin at 400 m",
        0.5,
    ),
    PaperClaim(
        "max_range_m",
        4000.0,
        "m",
        "IV (theoretical reach)",
        'maximum range of the link ("four kilometers")',
        500.0,
    ),
    *(
        PaperClaim(
            f"time_to_rsu_{int(v)}kmh_s",
            t,
            "s",
            "Table I",
            f"time from first reception at 400 m to the RSU at {int(v)} km/h",
            0.005,
        )
        for v, t in zip(TABLE1_SPEEDS_KMH, TABLE1_TIMES_S, strict=True)
    ),
    PaperClaim(
        "reference_rssi_distance_m",
        0.0,
        "m",
        "III.C, IV, Fig. 5, Fig. 7",
        "distance before the RSU where the -48 dBm trigger is reached (the paper brakes "
        "from the RSU, 80 m before the bump)",
        5.0,
        note="the paper places the trigger at the RSU; 5 m tolerance allowed",
    ),
    PaperClaim(
        "rsu_rssi_distance_m",
        0.0,
        "m",
        "III.C, IV, Fig. 5",
        "distance from the RSU where the -40.03 dBm average is received",
        5.0,
        note="'at the RSU'; 5 m tolerance allowed for the roadside offset",
    ),
)


def claim(claim_id: str) -> PaperClaim:
    """Return the claim with this id (``KeyError`` if unknown)."""
    for c in CLAIMS:
        if c.id == claim_id:
            return c
    raise KeyError(claim_id)


def parameter(name: str) -> PaperValue:
    """Return the parameter record with this name (``KeyError`` if unknown)."""
    for p in PARAMETERS:
        if p.name == name:
            return p
    raise KeyError(name)
