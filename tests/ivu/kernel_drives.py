"""Drives that exercise every sensor and branch of the compiled controller.

Run as a script (``python kernel_drives.py OUT.npz``) it saves their commands;
``test_kernel.py`` runs it once with Numba and once with ``NUMBA_DISABLE_JIT=1``
(the plain-Python fallback) and compares.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from ivu_support import drive, params

#: name -> (controller parameters, drive keyword arguments)
CASES: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {
    "radio": ({}, {}),
    "marker": ({}, {"marker_before_zone_m": 200.0}),
    "gnss": ({}, {"gnss": "fix", "marker_before_zone_m": 200.0}),
    "spoofed": ({}, {"gnss": "fix", "gnss_offset_m": 100.0}),
    "other": ({}, {"heading": -1}),
    "other_marker": ({}, {"heading": -1, "marker_before_zone_m": 200.0}),
    "reopened": ({}, {"marker_before_zone_m": 200.0, "receiver_offset_db": -15.0}),
    "heading": ({}, {"heading": -1, "gnss": "heading"}),
    "fallback": ({}, {"decoded": False, "generic_site": True}),
    "secured": ({"secured": True}, {"verified": False}),
    "exempt": ({}, {"exempt": True}),
}


def run_all() -> dict[str, np.ndarray]:
    """Every case on 6 vehicles for 50 s: stacked commands per case."""
    out: dict[str, np.ndarray] = {}
    for name, (kw, drive_kw) in CASES.items():
        d = drive(params(**kw), n=6, seed=7, duration_s=50.0, **drive_kw)
        out[f"{name}.limit"] = d.limit_mps
        out[f"{name}.state"] = d.state
        out[f"{name}.dist"] = d.dist_m
        out[f"{name}.alarm"] = d.alarm
    return out


if __name__ == "__main__":
    np.savez(sys.argv[1], **run_all())
