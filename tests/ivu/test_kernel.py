"""The compiled controller kernel: its mode codes, and the plain-Python fallback."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rfbump.ivu import kernel
from rfbump.ivu.controller import IvuMode
from rfbump.jit import HAVE_NUMBA

HERE = Path(__file__).parent


def test_mode_codes_match_the_kernel() -> None:
    for mode in IvuMode:
        assert getattr(kernel, f"M_{mode.name}") == int(mode)
    assert len({int(m) for m in IvuMode}) == len(IvuMode)


def _run(tmp_path: Path, name: str, *, jit: bool) -> dict[str, np.ndarray]:
    out = tmp_path / f"{name}.npz"
    env = dict(os.environ)
    if not jit:
        env["NUMBA_DISABLE_JIT"] = "1"
    subprocess.run(
        [sys.executable, str(HERE / "kernel_drives.py"), str(out)], check=True, env=env, timeout=600
    )
    with np.load(out) as z:
        return {k: z[k] for k in z.files}


@pytest.mark.skipif(not HAVE_NUMBA, reason="needs numba to compare compiled with plain Python")
def test_plain_python_fallback_gives_the_compiled_results(tmp_path: Path) -> None:
    compiled = _run(tmp_path, "compiled", jit=True)
    plain = _run(tmp_path, "plain", jit=False)
    assert compiled.keys() == plain.keys()
    for key, a in compiled.items():
        b = plain[key]
        if a.dtype.kind == "f":
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9, err_msg=key)
        else:
            np.testing.assert_array_equal(a, b, err_msg=key)
    # The cases did exercise the branches they are named for.
    brake = int(IvuMode.BRAKING)
    for name in ("radio", "marker", "gnss", "spoofed", "fallback"):
        assert (compiled[f"{name}.state"] == brake).any(), name
    assert compiled["spoofed.alarm"].any()
    assert (compiled["heading.state"] == int(IvuMode.IGNORING)).any()
    assert not (compiled["heading.state"] == brake).any()
    assert (compiled["exempt.state"] == int(IvuMode.EXEMPT)).all()
    assert (compiled["secured.state"] == int(IvuMode.LISTENING)).all()


@pytest.mark.skipif(not HAVE_NUMBA, reason="needs numba")
def test_the_kernel_is_compiled_without_reference_counting() -> None:
    # Half the kernel's time went to NRT's atomic reference counts (session 13);
    # a decorator change that brings them back should not pass unnoticed. The
    # plain-Python comparison above checks that the results do not change.
    from rfbump import jit

    assert jit._HAVE_NRT_OPTION  # the Numba the project installs has the option
    assert kernel.step_rows.targetoptions.get("_nrt") is False
