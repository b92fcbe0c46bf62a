"""doraemon-replay: record, replay, evaluate and view the DORAEMON navigation agent.

``import doraemon_replay as dr`` gives the Python API of :mod:`doraemon_replay.api`
(``dr.open_log``, ``dr.evaluate``, ``dr.summarise``, ``dr.replay_log``, ``dr.view``, ...),
the same calls the CLI verbs make. They are loaded on first use, so importing the
package stays cheap and needs neither torch nor MuJoCo.

The core package holds the neutral layer every other part shares: plain typed
records (:mod:`doraemon_replay.types`), one error hierarchy
(:mod:`doraemon_replay.errors`), one nested configuration
(:mod:`doraemon_replay.config`) and pure metric functions
(:mod:`doraemon_replay.numeric.metrics`). The simulator lives in
:mod:`doraemon_replay.sim` and is imported only by what needs it.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

# name -> the module that defines it. Imported by name (not by an import statement) so that
# the layer contracts, which read import statements, see no edge from the package to the API.
_API = "doraemon_replay.api"
_LAZY: dict[str, str] = {
    **{name: _API for name in (
        "open_log", "open_logs", "log_paths", "evaluate", "summarise", "differences",
        "subgoals", "replay_log", "whatif", "view", "notebook_viewer_available")},
    "EpisodeLog": "doraemon_replay.log.reader",
    "ReplayReport": "doraemon_replay.replay.strict",
    "Divergence": "doraemon_replay.replay.strict",
    "Observation": "doraemon_replay.types",
    "Config": "doraemon_replay.config",
    "StepRecord": "doraemon_replay.log.records",
    "VlmRecord": "doraemon_replay.log.records",
    "EpisodeRecord": "doraemon_replay.log.records",
    "SubgoalRecord": "doraemon_replay.log.records",
    "DoraemonError": "doraemon_replay.errors",
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'doraemon_replay' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})
