"""doraemon-replay: record, replay, evaluate and view the DORAEMON navigation agent.

The core package holds the neutral layer every other part shares: plain typed
records (:mod:`doraemon_replay.types`), one error hierarchy
(:mod:`doraemon_replay.errors`), one nested configuration
(:mod:`doraemon_replay.config`) and pure metric functions
(:mod:`doraemon_replay.metrics`). The simulator lives in
:mod:`doraemon_replay.sim` and is imported only by what needs it.
"""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__"]
