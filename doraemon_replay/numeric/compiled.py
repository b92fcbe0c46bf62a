"""The compiled kernels (``_kernels.c`` and one C file per domain, built by setup.py), where
the install built them.

The proposer's unprojection and corridor search (``agent/proposer.c``), the agent's depth
check (``agent/core.c``), the first row an arrow was drawn on, for the VLM key's hash
(``vlm/keys.c``), the paper AORI's visible cells and per-step update (``metrics.c``), a
segmentation frame's visible ids (``log/writer.c``) and fixedmath's dot and Gram matrix
(``fixedmath.c``) each have a numpy path and a compiled one that gives the same values bit
for bit (the same IEEE operations in the same order, or integers; tests run both).
Without a C compiler at install time the module is missing and the other paths run;
``DORAEMON_COMPILED=0`` runs them anyway.
"""

from __future__ import annotations

import os
from types import ModuleType

_built: ModuleType | None
try:
    from doraemon_replay import _kernels as _built
except ImportError:  # pragma: no cover - an install without a C compiler
    _built = None

BUILT: bool = _built is not None
ENABLED: bool = os.environ.get("DORAEMON_COMPILED", "1") != "0"  # tests switch it too


def kernels() -> ModuleType | None:
    """The compiled module when it was built and is switched on, else None."""
    return _built if ENABLED else None
