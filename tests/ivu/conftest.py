"""The IVU tests' helpers (:mod:`ivu_support`) are importable from this directory."""

from __future__ import annotations

import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))  # ivu_support
