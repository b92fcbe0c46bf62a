"""Refreshing a folder of golden logs on purpose: re-record, compare, then accept.

:func:`refresh` re-simulates every sim golden from its own metadata (house,
task, seeds, config) with today's code (:func:`recorders.resim.resim`),
serving VLM answers from the old log's cache and asking the backend only for
requests that changed (``--vlm-cache fallback``), and writes the new logs,
under their old names, into a staging folder outside the golden folder. A
robot or live golden has no house to rebuild: it is replayed strictly and
reported. A manifest in the staging folder records the SHA-256 of every
golden it was made from and the before/after table.

:func:`accept` moves the staged logs into the golden folder and keeps each
replaced log beside it as ``NAME.mcap.old`` (``.old2``, ... when taken), a
name the pytest plugin never collects. It refuses a staging folder made from
goldens that have changed since.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from contextlib import suppress
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from doraemon_replay.errors import DoraemonError, InputError, UsageError
from doraemon_replay.files.outputs import make_folder, output_error, publish, write_bytes

MANIFEST = "doraemon-golden-refresh.json"
MANIFEST_FORMAT = "doraemon-golden-refresh"
MANIFEST_VERSION = 1
_WORK = ".work"


@dataclass
class Metrics:
    steps: int
    success: bool | None  # None: a robot log without a goal
    spl: float | None
    aori_paper: float | None
    aori_position: float | None


@dataclass
class Outcome:
    """What refresh did with one golden: ``re-recorded``, ``replayed`` or ``failed``."""

    name: str
    how: str
    sha256: str
    before: Metrics | None = None
    after: Metrics | None = None
    first_divergent_step: int | None = None
    divergence: str = ""
    note: str = ""

    @property
    def staged(self) -> bool:
        return self.how == "re-recorded"


@dataclass
class Refresh:
    golden_dir: Path
    staging: Path
    outcomes: list[Outcome] = field(default_factory=list)

    def table(self) -> str:
        return before_after_table(self.outcomes)


def sha256_of(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def golden_logs(golden_dir: Path) -> list[Path]:
    """The goldens of a folder: its ``*.mcap`` files (not recursive), sorted by name."""
    if not golden_dir.is_dir():
        raise InputError(f"{golden_dir}: no such folder of golden logs")
    logs = sorted(golden_dir.glob("*.mcap"))
    if not logs:
        raise InputError(f"{golden_dir}: holds no .mcap log to refresh")
    return logs


def default_staging(golden_dir: Path) -> Path:
    """``DIR.refresh`` beside DIR: outside it, so nothing collects or overwrites a golden."""
    resolved = golden_dir.resolve()
    return resolved.parent / f"{resolved.name}.refresh"


def _check_staging(golden_dir: Path, staging: Path) -> None:
    g, s = golden_dir.resolve(), staging.resolve()
    if s == g or g in s.parents:
        raise UsageError(f"--staging {staging} is inside the golden folder {golden_dir}; "
                         "choose a folder outside it")
    if s in g.parents:
        raise UsageError(f"--staging {staging} contains the golden folder {golden_dir}; "
                         "choose a folder beside it")
    if s.exists() and not s.is_dir():
        raise InputError(f"{staging} is a file; choose another --staging folder")
    if s.is_dir() and any(s.iterdir()) and not (s / MANIFEST).is_file():
        raise InputError(f"{staging} holds files that golden refresh did not write; choose an "
                         "empty or new --staging folder")


def metrics_of(path: Path) -> Metrics:
    from evaluators.logs import evaluate_log

    row = evaluate_log(path)
    success = row.get("success")
    return Metrics(int(row["steps"]), None if success is None else bool(success), row.get("spl"),
                   row.get("aori_paper"), row.get("aori_position"))


def first_divergent_step(old: Path, new: Path) -> tuple[int | None, str]:
    """The first step whose logged decision differs between two logs, and what differs."""
    from doraemon_replay.log.reader import EpisodeLog
    from doraemon_replay.replay.compare import first_difference

    with EpisodeLog(old) as a, EpisodeLog(new) as b:
        before = [s.decision.to_json() if s.decision else None for s in a.steps()]
        after = [s.decision.to_json() if s.decision else None for s in b.steps()]
    for i, (x, y) in enumerate(zip(before, after, strict=False)):
        diff = first_difference(x, y)
        if diff is not None:
            return i, (f"step {i}: {diff.path} differs: logged {_short(diff.logged)}, "
                       f"re-recorded {_short(diff.replayed)}")
    if len(before) != len(after):
        n = min(len(before), len(after))
        return n, f"step {n}: the old log has {len(before)} steps, the new one {len(after)}"
    return None, ""


def _short(value: Any, n: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= n else text[: n - 3] + "..."


def _backend_of(logged_backend: str | None, vlm: str | None) -> str:
    from doraemon_replay.vlm.backends import BACKENDS

    if vlm is not None:
        return vlm
    logged = (logged_backend or "standin").split(":")[0]
    # standin:<profile> (and the old oracle) re-record with the stand-in; its profile comes
    # from the log's own config (vlm.standin).
    return logged if logged in BACKENDS else "standin"


def _refresh_one(old: Path, staging: Path, *, vlm: str | None, vlm_model: str | None,
                 vlm_base_url: str | None) -> Outcome:
    from doraemon_replay.log.reader import EpisodeLog
    from doraemon_replay.replay.strict import replay_log
    from recorders.resim import resim

    outcome = Outcome(old.name, "failed", sha256_of(old))
    try:
        with EpisodeLog(old) as log:
            source, backend = log.source, log.vlm_backend
            has_house = log.meta.house is not None
        outcome.before = metrics_of(old)
        if source != "sim" or not has_house:
            report = replay_log(old)
            outcome.how = "replayed"
            outcome.note = f"a {source} log: no house to re-record, replayed instead"
            if report.first is not None:
                outcome.first_divergent_step = report.first.step
                outcome.divergence = report.first.describe()
            return outcome
        work = staging / _WORK
        shutil.rmtree(work, ignore_errors=True)
        new, _ = resim(old, work, cache_mode="fallback", vlm=_backend_of(backend, vlm),
                       vlm_model=vlm_model, vlm_base_url=vlm_base_url, force=True)
        staged = staging / old.name
        publish(new, staged)
        shutil.rmtree(work, ignore_errors=True)
        outcome.how = "re-recorded"
        outcome.after = metrics_of(staged)
        outcome.first_divergent_step, outcome.divergence = first_divergent_step(old, staged)
    except DoraemonError as exc:
        outcome.how = "failed"
        outcome.note = str(exc)
    return outcome


def refresh(golden_dir: str | Path, staging: str | Path | None = None, *, vlm: str | None = None,
            vlm_model: str | None = None, vlm_base_url: str | None = None) -> Refresh:
    """Re-record every golden into ``staging`` (default ``DIR.refresh``); DIR is not touched."""
    from tqdm import tqdm

    golden_dir = Path(golden_dir)
    staging = Path(staging) if staging is not None else default_staging(golden_dir)
    logs = golden_logs(golden_dir)
    _check_staging(golden_dir, staging)
    make_folder(staging, purpose="--staging: ")
    head = {"format": MANIFEST_FORMAT, "version": MANIFEST_VERSION,
            "golden_dir": str(golden_dir.resolve())}
    # Marked ours but incomplete at once: an interrupted refresh is neither accepted nor refused.
    write_bytes(staging / MANIFEST, (json.dumps(head | {"complete": False, "logs": []})
                                     + "\n").encode(), force=True, flag="--staging")
    for leftover in staging.glob("*.mcap"):  # our own earlier staging: replaced, like demo-output
        try:
            leftover.unlink()
        except OSError as exc:
            raise output_error(leftover, exc) from None
    result = Refresh(golden_dir, staging)
    for old in tqdm(logs, desc="golden refresh", unit="log", disable=len(logs) < 2):
        result.outcomes.append(_refresh_one(old, staging, vlm=vlm, vlm_model=vlm_model,
                                            vlm_base_url=vlm_base_url))
    shutil.rmtree(staging / _WORK, ignore_errors=True)
    manifest = head | {"complete": True, "table": result.table(),
                       "logs": [asdict(o) | {"staged": o.staged} for o in result.outcomes]}
    write_bytes(staging / MANIFEST, (json.dumps(manifest, indent=1, sort_keys=True)
                                     + "\n").encode(), force=True, flag="--staging")
    return result


def read_manifest(staging: Path) -> dict[str, Any] | None:
    try:
        manifest = json.loads((staging / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None
    if not isinstance(manifest, dict) or manifest.get("format") != MANIFEST_FORMAT:
        return None
    return manifest


def staging_is_current(golden_dir: Path, staging: Path) -> bool:
    """True when ``staging`` was refreshed from exactly the goldens DIR holds now."""
    manifest = read_manifest(staging)
    if manifest is None or not manifest.get("complete") or \
            manifest.get("golden_dir") != str(golden_dir.resolve()):
        return False
    logs = {p.name: p for p in golden_dir.glob("*.mcap")}
    listed = {e["name"]: e for e in manifest.get("logs", [])}
    if set(logs) != set(listed):
        return False
    for name, entry in listed.items():
        if entry.get("staged") and not (staging / name).is_file():
            return False
        if sha256_of(logs[name]) != entry.get("sha256"):
            return False
    return True


def backup_name(path: Path) -> Path:
    """``NAME.mcap.old``, or ``.old2``, ``.old3``, ...: the first name not taken."""
    n = 1
    while True:
        candidate = path.with_name(path.name + (".old" if n == 1 else f".old{n}"))
        if not candidate.exists():
            return candidate
        n += 1


def accept(golden_dir: str | Path, staging: str | Path | None = None) -> list[tuple[Path, Path]]:
    """Move the staged logs into DIR; each replaced golden is kept as a ``.old`` file.

    Returns ``(golden, kept_old)`` pairs. Refuses a staging folder that was not
    refreshed from the goldens DIR holds now.
    """
    golden_dir = Path(golden_dir)
    staging = Path(staging) if staging is not None else default_staging(golden_dir)
    if not staging_is_current(golden_dir, staging):
        raise InputError(f"{staging} was not refreshed from the goldens {golden_dir} holds now; "
                         f"run 'doraemon golden refresh {golden_dir}' first")
    manifest = read_manifest(staging)
    assert manifest is not None
    moved: list[tuple[Path, Path]] = []
    for entry in manifest["logs"]:
        if not entry.get("staged"):
            continue
        golden = golden_dir / entry["name"]
        kept = backup_name(golden)
        try:
            golden.replace(kept)
        except OSError as exc:  # a read-only DIR: the first move fails, nothing has moved
            raise output_error(golden, exc) from None
        try:
            shutil.move(str(staging / entry["name"]), str(golden))
        except OSError as exc:
            raise output_error(golden, exc) from None
        moved.append((golden, kept))
    with suppress(OSError):  # the goldens are in place; a staging folder left is harmless
        (staging / MANIFEST).unlink()
        if not any(staging.iterdir()):
            staging.rmdir()
    return moved


def _yes_no(value: bool | None) -> str:
    return "-" if value is None else ("yes" if value else "no")


def _pct(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f}"


def _pair(before: str, after: str | None) -> str:
    if after is None:
        return before
    return f"{before} (same)" if before == after else f"{before} -> {after}"


def before_after_table(outcomes: list[Outcome]) -> str:
    """One row per golden: steps, success, SPL, both AORIs (%) and the first divergent step."""
    header = ["log", "refresh", "steps", "success", "SPL (%)", "AORI paper (%)",
              "AORI position (%)", "first divergent step"]
    rows: list[list[str]] = []
    notes: list[str] = []
    for o in outcomes:
        b, a = o.before, o.after
        if b is None:
            rows.append([o.name, o.how, "-", "-", "-", "-", "-", "-"])
        else:
            rows.append([
                o.name, o.how,
                _pair(str(b.steps), None if a is None else str(a.steps)),
                _pair(_yes_no(b.success), None if a is None else _yes_no(a.success)),
                _pair(_pct(b.spl), None if a is None else _pct(a.spl)),
                _pair(_pct(b.aori_paper), None if a is None else _pct(a.aori_paper)),
                _pair(_pct(b.aori_position), None if a is None else _pct(a.aori_position)),
                "none" if o.first_divergent_step is None and o.how != "failed"
                else ("-" if o.first_divergent_step is None else str(o.first_divergent_step)),
            ])
        if o.divergence:
            notes.append(f"{o.name}: {o.divergence}")
        if o.note:
            notes.append(f"{o.name}: {o.note}")
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()
             for r in [header, *rows]]
    return "\n".join(lines + notes)
