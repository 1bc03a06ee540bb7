"""Backends loaded lazily by name: the one loader the radio and GNSS registries share.

A registry maps a backend's name to ``(module, class, extra)``; the module
is imported only when that backend is chosen, so a missing optional
dependency fails then, with the ``pip install 'rfbump[extra]'`` that
brings it.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping

from rfbump.errors import BackendNotFoundError, BackendUnavailableError


def load_backend(kind: str, registry: Mapping[str, tuple[str, str, str]], name: str) -> type:
    """The class registered under ``name`` in ``registry`` (``kind``: "radio", "GNSS", ...).

    Raises
    ------
    BackendNotFoundError
        No backend has that name (the message lists those that exist).
    BackendUnavailableError
        Its module cannot be imported: an optional dependency is missing.
    """
    try:
        module_name, class_name, extra = registry[name]
    except (KeyError, TypeError):
        raise BackendNotFoundError(
            f"no {kind} backend {name!r}; available: {', '.join(sorted(registry))}"
        ) from None
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise BackendUnavailableError(
            f"{kind} backend {name!r} needs {exc.name!r}: pip install 'rfbump[{extra}]'"
        ) from exc
    cls: type = getattr(module, class_name)
    return cls
