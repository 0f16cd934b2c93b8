"""Frame-0 initialisers (paper B.1): one box and label per expected entity (``oracle``, ``qwen3vl``).

The name -> backend table lives here, above the backends, so each backend imports only
:mod:`.base` and none is imported back (import-linter ``acyclic_siblings``); importing the
Qwen3-VL backend is light (transformers loads when it is built).
"""

from __future__ import annotations

from typing import Any

from watchdog.core.errors import UnknownNameError
from watchdog.perception.initialisers.base import Initialiser, OracleInitialiser
from watchdog.perception.initialisers.qwen3vl import Qwen3VLInitialiser

INITIALISERS = ("oracle", "qwen3vl")


def make_initialiser(name: str, **kwargs: Any) -> Initialiser:
    """Build an initialiser by name (``oracle`` or ``qwen3vl``) with backend arguments.

    Raises:
        UnknownNameError: unknown ``name``.
        NotAvailableError: ``qwen3vl`` without transformers or without a local model.
    """
    if name == "oracle":
        return OracleInitialiser(**kwargs)
    if name == "qwen3vl":
        return Qwen3VLInitialiser(**kwargs)
    raise UnknownNameError(f"unknown initialiser {name!r}; known: {', '.join(INITIALISERS)}")
