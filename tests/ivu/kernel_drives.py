"""Drives that exercise every estimator and branch of the compiled controller.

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

from ivu_support import drive
from rfbump.ivu.controller import IvuParams

#: name -> (controller parameters, drive keyword arguments)
CASES: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {
    "fit": ({}, {}),
    "fit_depart": ({}, {"x0_m": 700.0}),
    "inversion": ({"estimator": "inversion"}, {}),
    "threshold": ({"estimator": "threshold"}, {}),
    "fallback": ({}, {"decoded": False}),
    "secured": ({"secured": True}, {"verified": False}),
    "unserved": ({}, {"served_direction": False}),
    "exempt": ({}, {"exempt": True}),
}


def run_all() -> dict[str, np.ndarray]:
    """Every case on 12 vehicles with 6 dB of scatter: stacked commands per case."""
    out: dict[str, np.ndarray] = {}
    for name, (params, kwargs) in CASES.items():
        d = drive(IvuParams(**params), n=12, sigma_db=6.0, seed=7, duration_s=60.0, **kwargs)
        out[f"{name}.limit"] = d.limit_mps
        out[f"{name}.state"] = d.state
        out[f"{name}.dist"] = d.dist_m
        out[f"{name}.dir"] = d.direction
    return out


if __name__ == "__main__":
    np.savez(sys.argv[1], **run_all())
