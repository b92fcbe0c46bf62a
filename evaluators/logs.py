"""Evaluating logs: the measures over a log's step and episode records, streamed."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from doraemon_replay.config import Config
from doraemon_replay.log.reader import EpisodeLog

from evaluators.measures import evaluate_episode


def evaluate_log(path: str | Path, config: Config | None = None) -> dict[str, Any]:
    """The default measures of one log (the log's own config unless one is given)."""
    with EpisodeLog(path) as log:
        cfg = config
        if cfg is None and isinstance(log.metadata.get("config"), dict):
            cfg = Config.from_dict(log.metadata["config"])
        return evaluate_episode(log.steps(), log.episode(), cfg)
