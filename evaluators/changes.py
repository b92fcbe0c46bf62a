"""How much a setting changes what the agent does: per setting, in how many episodes the action
sequence (and the Exec prompts) differ from the baseline's run of the same episode.

Logs are paired by house seed and episode index; a log's setting is its value of every config
key that differs between the logs (``record --grid`` makes such folders). The baseline is the
setting equal to the preset on every such key (else the first setting in sorted order).
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from doraemon_replay.config import PRESETS, Config, all_keys, get_value, preset
from doraemon_replay.log.reader import EpisodeLog


@dataclass(frozen=True)
class Run:
    path: Path
    episode: tuple[Any, Any]
    config: Config
    actions: tuple[str, ...]
    exec_prompts: tuple[str, ...]


def read_run(path: str | Path) -> Run:
    with EpisodeLog(path) as log:
        cfg, seeds = log.config, log.seeds
        actions = tuple(json.dumps(s.action.to_json() if s.action else None, sort_keys=True)
                        for s in log.steps())
        prompts = tuple(r.prompt for r in log.vlm_records() if r.role == "exec")
    return Run(Path(path), (seeds.house_seed, seeds.episode_index), cfg, actions, prompts)


def action_changes(paths: Iterable[str | Path]) -> list[dict[str, Any]]:
    """One row per non-baseline setting: ``setting``, ``episodes`` (paired with the baseline),
    ``actions_changed`` and ``exec_prompts_changed`` (counts of episodes)."""
    rows = []
    for setting, base_setting, pairs in _paired([read_run(p) for p in paths]):
        rows.append({
            "setting": setting, "baseline": base_setting,
            "episodes": len(pairs),
            "actions_changed": sum(a.actions != b.actions for a, b in pairs),
            "exec_prompts_changed": sum(a.exec_prompts != b.exec_prompts for a, b in pairs),
        })
    return rows


def _paired(runs: list[Run]) -> list[tuple[str, str, list[tuple[Run, Run]]]]:
    """Per non-baseline setting: (its name, the baseline's name, (baseline run, its run) per
    episode both ran)."""
    if not runs:
        return []
    keys = [k for k in all_keys(runs[0].config) if k != "vlm.backend"
            and len({json.dumps(get_value(r.config, k)) for r in runs}) > 1]

    def setting(r: Run) -> tuple[Any, ...]:
        return tuple(get_value(r.config, k) for k in keys)

    by_setting: dict[tuple[Any, ...], dict[tuple[Any, Any], Run]] = {}
    for r in runs:
        by_setting.setdefault(setting(r), {})[r.episode] = r
    name = runs[0].config.preset
    ref = preset(name) if name in PRESETS else Config()
    default = tuple(get_value(ref, k) for k in keys)
    ordered = sorted(by_setting, key=lambda s: json.dumps(s))
    base_key = default if default in by_setting else ordered[0]
    base = by_setting[base_key]
    out = []
    for s in ordered:
        if s == base_key:
            continue
        out.append((
            " ".join(f"{k}={v}" for k, v in zip(keys, s, strict=True)
                     if v != get_value(ref, k)) or "(preset)",
            " ".join(f"{k}={v}" for k, v in zip(keys, base_key, strict=True)),
            [(base[e], r) for e, r in by_setting[s].items() if e in base]))
    return out


def episode_changes(paths: Iterable[str | Path]) -> list[dict[str, Any]]:
    """One row per episode of a non-baseline setting, paired as :func:`action_changes` pairs
    them: ``setting``, ``baseline``, ``log``, ``baseline_log``, ``actions_changed`` and
    ``first_changed_step`` (the first step whose action differs, or where one run ended
    earlier; None when none differs)."""
    rows = []
    for setting, base_setting, pairs in _paired([read_run(p) for p in paths]):
        for a, b in pairs:
            same = zip(a.actions, b.actions, strict=False)
            first = next((i for i, (x, y) in enumerate(same) if x != y), None)
            if first is None and len(a.actions) != len(b.actions):
                first = min(len(a.actions), len(b.actions))
            rows.append({"setting": setting, "baseline": base_setting, "log": b.path.name,
                         "baseline_log": a.path.name, "actions_changed": first is not None,
                         "first_changed_step": first})
    return rows


def format_changes(rows: list[dict[str, Any]]) -> str:
    if not rows:
        return "action changes: every log has the same setting; nothing to compare"
    lines = [f"action changes against {rows[0]['baseline']} (episodes paired by house and index):"]
    for r in rows:
        lines.append(f"  {r['setting']}: actions differ in {r['actions_changed']} of "
                     f"{r['episodes']} episodes, Exec prompts in {r['exec_prompts_changed']}")
    return "\n".join(lines)
