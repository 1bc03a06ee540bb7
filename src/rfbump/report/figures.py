"""The paper's Fig. 5, 6 and 7, regenerated from its own model (PNG files).

Fig. 5: received power at the IVU against distance from the RSU (eq. 3, 4).
Fig. 6: link margin against distance (eq. 5).
Fig. 7: speed against distance while braking from 120 km/h (eq. 2).
Each figure marks the paper's values (-48 dBm reference, 400 m, 16 dB,
80 m) next to what the model gives.
"""

from __future__ import annotations

import pathlib

import numpy as np

from rfbump import paper
from rfbump.physics import kinematics
from rfbump.radio import link_budget
from rfbump.report.document import matplotlib_agg
from rfbump.units import kmh_to_mps, mps_to_kmh

_BOX = {"boxstyle": "round,pad=0.3", "fc": "white", "ec": "0.6", "alpha": 0.92}


def fig5_rx_power(path: pathlib.Path) -> pathlib.Path:
    """Fig. 5: received power [dBm] against distance [m], log distance axis."""
    plt = matplotlib_agg()
    d = np.geomspace(1.0, 5000.0, 600)
    p = link_budget.rx_power_dbm(d)
    d_ref = link_budget.distance_for_rx_power_m(paper.REFERENCE_RSSI_DBM)
    d_rsu = link_budget.distance_for_rx_power_m(paper.RSU_AVG_RSSI_DBM)
    p400 = link_budget.rx_power_dbm(paper.MIN_LINK_RANGE_M)
    sens = link_budget.TABLE_II.rx_sensitivity_dbm
    d_max = link_budget.max_range_m()

    fig, ax = plt.subplots()
    ax.semilogx(d, p, color="tab:blue", lw=2.2, label="received power, free space (eq. 3, 4)")
    ax.axhline(paper.REFERENCE_RSSI_DBM, color="tab:red", ls="--", lw=1.3)
    ax.axhline(sens, color="0.3", ls=":", lw=1.3)
    ax.axvline(paper.MIN_LINK_RANGE_M, color="tab:green", ls="--", lw=1.2)
    ax.plot([d_ref], [paper.REFERENCE_RSSI_DBM], "o", color="tab:red", ms=7)
    ax.plot([d_rsu], [paper.RSU_AVG_RSSI_DBM], "s", color="tab:purple", ms=7)
    ax.plot([paper.MIN_LINK_RANGE_M], [p400], "o", color="tab:green", ms=7)
    ax.plot([d_max], [sens], "o", color="0.3", ms=7)
    ax.annotate(
        f"-48 dBm reference (trigger)\nreached {d_ref:.1f} m from the RSU",
        (d_ref, paper.REFERENCE_RSSI_DBM),
        xytext=(40, -30),
        textcoords="offset points",
        bbox=_BOX,
        arrowprops={"arrowstyle": "->", "color": "tab:red"},
    )
    ax.annotate(
        f"-40.03 dBm average 'at the RSU'\nreached {d_rsu:.1f} m from it",
        (d_rsu, paper.RSU_AVG_RSSI_DBM),
        xytext=(25, 22),
        textcoords="offset points",
        bbox=_BOX,
        arrowprops={"arrowstyle": "->", "color": "tab:purple"},
    )
    ax.annotate(
        f"400 m (first reception):\n{p400:.1f} dBm",
        (paper.MIN_LINK_RANGE_M, p400),
        xytext=(-230, -40),
        textcoords="offset points",
        bbox=_BOX,
        arrowprops={"arrowstyle": "->", "color": "tab:green"},
    )
    ax.annotate(
        f"sensitivity {sens:.0f} dBm\nreached at {d_max / 1000:.2f} km",
        (d_max, sens),
        xytext=(-210, -32),
        textcoords="offset points",
        bbox=_BOX,
        arrowprops={"arrowstyle": "->", "color": "0.3"},
    )
    ax.set_xlabel("distance from the RSU [m] (log scale)")
    ax.set_ylabel("received power at the IVU [dBm]")
    ax.set_title("Fig. 5 (regenerated): received power against distance, 2.4 GHz, Table II")
    ax.set_xlim(1.0, 5000.0)
    ax.set_ylim(-105.0, -10.0)
    ax.legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def fig6_link_margin(path: pathlib.Path) -> pathlib.Path:
    """Fig. 6: link margin [dB] against distance [m]."""
    plt = matplotlib_agg()
    d = np.linspace(10.0, 4500.0, 900)
    m = link_budget.link_margin_db(d)
    m400 = link_budget.link_margin_db(paper.MIN_LINK_RANGE_M)
    d_max = link_budget.max_range_m()
    m4k = link_budget.link_margin_db(4000.0)

    fig, ax = plt.subplots()
    ax.plot(d, m, color="tab:blue", lw=2.2, label="link margin (eq. 5), Table II")
    ax.fill_between(d, m, 0, where=m < 0, color="tab:red", alpha=0.12, label="no link")
    ax.axhline(0.0, color="0.2", lw=1.0)
    ax.plot([paper.MIN_LINK_RANGE_M], [m400], "o", color="tab:green", ms=7)
    ax.plot([d_max], [0.0], "o", color="tab:blue", ms=7)
    ax.plot([4000.0], [m4k], "X", color="tab:red", ms=9)
    ax.annotate(
        f"400 m: {m400:.1f} dB\n(paper: 16 dB)",
        (paper.MIN_LINK_RANGE_M, m400),
        xytext=(30, 10),
        textcoords="offset points",
        bbox=_BOX,
        arrowprops={"arrowstyle": "->", "color": "tab:green"},
    )
    ax.annotate(
        f"margin = 0 at {d_max:.0f} m\n(maximum range)",
        (d_max, 0.0),
        xytext=(-150, 40),
        textcoords="offset points",
        bbox=_BOX,
        arrowprops={"arrowstyle": "->", "color": "tab:blue"},
    )
    ax.annotate(
        f"paper's 'four kilometers':\nmargin there {m4k:.1f} dB",
        (4000.0, m4k),
        xytext=(-110, 70),
        textcoords="offset points",
        bbox=_BOX,
        arrowprops={"arrowstyle": "->", "color": "tab:red"},
    )
    ax.set_xlabel("distance from the RSU [m]")
    ax.set_ylabel("link margin [dB]")
    ax.set_title("Fig. 6 (regenerated): link margin against distance, 2.4 GHz, Table II")
    ax.set_xlim(0.0, 4500.0)
    ax.set_ylim(-10.0, 45.0)
    ax.legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def fig7_speed_distance(path: pathlib.Path) -> pathlib.Path:
    """Fig. 7: speed [km/h] against distance [m] braking from 120 km/h."""
    plt = matplotlib_agg()
    u = kmh_to_mps(paper.MAX_SPEED_KMH)
    v6 = kmh_to_mps(paper.BUMP_SPEED_KMH)
    a = kinematics.effective_decel_mps2()
    s = np.linspace(0.0, 100.0, 801)
    v_stop = mps_to_kmh(kinematics.speed_after_distance_mps(u, s, a))
    v_bump = mps_to_kmh(kinematics.speed_after_distance_mps(u, s, a, v6))
    v_g = mps_to_kmh(kinematics.speed_after_distance_mps(u, s, paper.G_MPS2))
    s_stop = kinematics.stopping_distance_m(u)
    s_bump = kinematics.braking_distance_m(u, a, v6)
    s_g = kinematics.braking_distance_m(u, paper.G_MPS2)

    fig, ax = plt.subplots()
    ax.plot(s, v_stop, color="tab:blue", lw=2.2, label=f"eq. (2), mu*g = {a:.0f} m/s², to 0")
    ax.plot(s, v_bump, color="tab:orange", lw=1.6, ls="--", label="eq. (2), 7 m/s², to 6 km/h")
    ax.plot(s, v_g, color="0.5", lw=1.4, ls=":", label="with 10 m/s² (g, not mu*g)")
    ax.axvline(paper.RSU_BEFORE_BUMP_M, color="tab:red", ls="--", lw=1.3)
    ax.axhline(paper.BUMP_SPEED_KMH, color="tab:green", ls="--", lw=1.2)
    ax.plot([s_stop], [0.0], "o", color="tab:blue", ms=7, clip_on=False)
    ax.plot([s_g], [0.0], "o", color="0.5", ms=7, clip_on=False)
    ax.annotate(
        f"stops at {s_stop:.1f} m\n(6 km/h at {s_bump:.1f} m)",
        (s_stop, 0.0),
        xytext=(18, 45),
        textcoords="offset points",
        bbox=_BOX,
        arrowprops={"arrowstyle": "->", "color": "tab:blue"},
    )
    ax.annotate(
        f"stops at {s_g:.1f} m with 10 m/s²",
        (s_g, 0.0),
        xytext=(-200, 30),
        textcoords="offset points",
        bbox=_BOX,
        arrowprops={"arrowstyle": "->", "color": "0.5"},
    )
    ax.text(
        paper.RSU_BEFORE_BUMP_M + 1.0,
        55.0,
        "bump site:\n80 m after the RSU\n(paper)",
        color="tab:red",
        bbox=_BOX,
    )
    ax.text(2.0, paper.BUMP_SPEED_KMH + 2.0, "6 km/h zone speed", color="tab:green")
    ax.set_xlabel("distance travelled since braking starts at the RSU [m]")
    ax.set_ylabel("speed [km/h]")
    ax.set_title("Fig. 7 (regenerated): speed against distance, braking from 120 km/h")
    ax.set_xlim(0.0, 100.0)
    ax.set_ylim(0.0, 130.0)
    ax.legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
