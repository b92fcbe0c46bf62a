"""``doraemon report``'s page: one self-contained HTML file over many logs.

What it holds: the summary table per group (``doraemon eval``'s, from the same
:func:`evaluators.table.summarise` and :func:`~evaluators.table.differences`, with its notes
naming the VLM backend and both AORI variants), the plots, one sortable and filterable row per
episode (the same row ``eval --json`` prints, from :func:`evaluators.logs.evaluate_row`) with a
top-down thumbnail and the ``doraemon view LOG --web`` command, the divergent step of each
episode a replay report (``replay --report`` JSON or ``--junit`` XML) names, the episodes whose
actions changed between settings (``--action-changes``), the means of ``doraemon sweep``
tables, and every input that could not be read.

Plots are inline SVG from matplotlib's SVG backend, not a JavaScript plotting library: the
page must open from a CI artifact with the network off and stay small, and an SVG is a few
kilobytes of markup that any browser draws without running code, where Plotly's or Vega's
inlined runtime alone is 1-3 MB per page; matplotlib is what ``eval --plots`` already draws
with, so the figures look the same. The interaction a reader needs (sorting and filtering
the episodes) is a few lines of plain JavaScript in the page. The page has no time stamp: the
same inputs give the same bytes.
"""

from __future__ import annotations

import base64
import html
import io
import json
import re
import shlex
import xml.etree.ElementTree as ET
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from doraemon_replay.errors import DoraemonError, InputError, UsageError
from evaluators.logs import INJECTED_KINDS, evaluate_row, fill_setting_columns
from evaluators.table import (
    BOOTSTRAP_SAMPLES,
    BOOTSTRAP_SEED,
    SUMMARY_METRICS,
    bootstrap_mean,
    differences,
    summarise,
    sweep_summary,
    table_notes,
)
from evaluators.thumbnails import trajectory_svg

LOG_SUFFIXES = (".mcap",)
TABLE_SUFFIXES = (".parquet",)
REPLAY_SUFFIXES = (".json", ".xml")


@dataclass
class Inputs:
    """The paths ``doraemon report`` was given, by kind (a folder stands for its logs)."""

    logs: list[Path] = field(default_factory=list)
    tables: list[Path] = field(default_factory=list)
    replays: list[Path] = field(default_factory=list)

    @classmethod
    def of(cls, paths: Sequence[str | Path]) -> Inputs:
        out = cls()
        seen: set[Path] = set()
        for raw in paths:
            p = Path(raw)
            found = sorted(p.glob("*.mcap")) if p.is_dir() else [p]
            for f in found:
                if f.resolve() in seen:
                    continue
                seen.add(f.resolve())
                name = f.name.lower()
                if name.endswith(LOG_SUFFIXES):
                    out.logs.append(f)
                elif name.endswith(TABLE_SUFFIXES):
                    out.tables.append(f)
                elif name.endswith(REPLAY_SUFFIXES):
                    out.replays.append(f)
                else:
                    raise UsageError(f"{f}: not a log (.mcap), a table of eval or sweep "
                                     "(.parquet) or a replay report (.json, .xml)")
        if not out.logs and not out.tables:
            raise UsageError("name at least one log (.mcap), a folder of logs or an eval/sweep "
                             "table (.parquet)")
        return out


@dataclass
class Report:
    html: str
    episodes: int
    skipped: list[tuple[str, str]]  # (input, why)


def read_replay(path: Path) -> dict[str, dict[str, Any]]:
    """A replay report's verdict per log file name: ``ok``, ``step`` and ``field`` of the first
    divergence (None when it matched), ``text``."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read the replay report ({exc})") from None
    out: dict[str, dict[str, Any]] = {}
    if path.suffix.lower() == ".json":
        try:
            rows = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(f"{path}: not a replay --report JSON ({exc})") from None
        if not isinstance(rows, list) or not all(isinstance(r, dict) and "log" in r for r in rows):
            raise InputError(f"{path}: not a replay --report JSON (a list of per-log results)")
        for r in rows:
            first = r.get("first_divergence") or {}
            out[Path(str(r["log"])).name] = {
                "ok": bool(r.get("ok")) and "unreadable" not in r, "step": first.get("step"),
                "field": first.get("field"), "text": r.get("text") or r.get("unreadable") or ""}
        return out
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise InputError(f"{path}: not a replay --junit XML ({exc})") from None
    for case in root.iter("testcase"):
        bad = case.find("failure")
        if bad is None:
            bad = case.find("error")
        message = bad.get("message", "") if bad is not None else ""
        m = re.match(r"step (\d+): (\S+)", message)
        out[str(case.get("name"))] = {"ok": bad is None, "step": int(m[1]) if m else None,
                                      "field": m[2] if m else None, "text": message}
    return out


def _clean(value: Any) -> Any:
    if isinstance(value, float) and value != value:
        return None
    if isinstance(value, np.generic):
        return value.item()
    return value


def _label(row: Any, by: Sequence[str]) -> str:
    return "/".join(str(row[c]) for c in by if c in row) or "all"


def _svg(fig: Any) -> str:
    import matplotlib.pyplot as plt

    buf = io.StringIO()
    fig.savefig(buf, format="svg", metadata={"Date": None, "Creator": None, "Format": None,
                                             "Type": None})
    plt.close(fig)
    text = buf.getvalue()
    text = text[text.index("<svg"):]
    return re.sub(r"<metadata>.*?</metadata>", "", text, flags=re.S)


def _plt() -> Any:
    from evaluators.plots import _plt as plots_plt

    plt = plots_plt()
    plt.rcParams.update({"svg.fonttype": "none"})  # text stays text: smaller, searchable
    return plt


def plots(rows: pd.DataFrame, by: Sequence[str], subgoals: pd.DataFrame | None
          ) -> list[tuple[str, str, str]]:
    """(id, title, SVG) of each figure the page shows."""
    plt = _plt()
    present = [c for c in by if c in rows.columns]
    groups = list(rows.groupby(present, dropna=False)) if present else [((), rows)]
    labels = ["/".join(map(str, k if isinstance(k, tuple) else (k,))) or "all" for k, _ in groups]
    out = []

    fig, ax = plt.subplots(figsize=(4.4, 2.8))
    x = np.arange(len(groups))
    for off, (col, head) in ((-0.2, ("success", "SR (%)")), (0.2, ("spl", "SPL (%)"))):
        means, lo, hi = [], [], []
        for _, g in groups:
            vals = pd.to_numeric(g[col], errors="coerce").dropna().to_numpy(dtype=float) * 100
            m = float(vals.mean()) if len(vals) else 0.0
            a, b = bootstrap_mean(vals) if len(vals) else (m, m)
            means.append(m)
            lo.append(m - a)
            hi.append(b - m)
        ax.bar(x + off, means, 0.4, yerr=[lo, hi], capsize=3, label=head)
    ax.set_xticks(x, [lb[:32] for lb in labels], rotation=12, ha="right", fontsize=7)
    ax.set_ylim(0, 105)
    ax.set_ylabel("%")
    ax.legend(fontsize=7)
    ax.set_title(f"SR and SPL, bootstrap 95% intervals (seed {BOOTSTRAP_SEED})", fontsize=8)
    fig.tight_layout()
    out.append(("plot-sr-spl", "SR and SPL per group", _svg(fig)))

    fig, axes = plt.subplots(1, 3, figsize=(7.6, 2.8))
    for ax, col, head in ((axes[0], "aori_paper", "AORI paper"),
                          (axes[1], "aori_position", "AORI position"), (axes[2], "steps", "steps")):
        series = [pd.to_numeric(g[col], errors="coerce").dropna().to_numpy(dtype=float)
                  if col in g else np.array([]) for _, g in groups]
        allv = np.concatenate(series) if series else np.array([])
        if allv.size:
            edges = np.histogram_bin_edges(allv, bins=min(12, max(3, allv.size // 2)))
            for vals, lb in zip(series, labels, strict=True):
                if vals.size:
                    ax.hist(vals, bins=edges, histtype="step", lw=1.2, label=lb[:24])
        ax.set_title(head + (" (lower is better)" if col != "steps" else ""), fontsize=8)
        ax.set_ylabel("episodes", fontsize=7)
    axes[2].legend(fontsize=6)
    fig.tight_layout()
    out.append(("plot-distributions", "Distributions of AORI and steps", _svg(fig)))

    injected = [f"vlm_injected_{k}" for k in INJECTED_KINDS if f"vlm_injected_{k}" in rows]
    if injected and pd.to_numeric(rows[injected].stack(), errors="coerce").fillna(0).sum() > 0:
        fig, ax = plt.subplots(figsize=(6, 2.6))
        width = 0.8 / len(groups)
        for i, ((_, g), lb) in enumerate(zip(groups, labels, strict=True)):
            counts = [pd.to_numeric(g[c], errors="coerce").fillna(0).sum() for c in injected]
            ax.bar(np.arange(len(injected)) + i * width, counts, width, label=lb[:24])
        ax.set_xticks(np.arange(len(injected)) + 0.4 - width / 2,
                      [c.removeprefix("vlm_injected_") for c in injected], fontsize=7)
        ax.set_ylabel("answers")
        ax.legend(fontsize=6)
        ax.set_title("the stand-in's injected errors per kind", fontsize=8)
        fig.tight_layout()
        out.append(("plot-injected", "The stand-in's injected errors", _svg(fig)))

    if subgoals is not None and not subgoals.empty:
        from evaluators.subgoals import by_subgoal_index, kind_summary

        kinds, index = kind_summary(subgoals), by_subgoal_index(subgoals)
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(8, 2.8))
        xk = np.arange(len(kinds))
        a1.bar(xk - 0.2, kinds["SR (%)"].fillna(0), 0.4, label="SR (%)")
        a1.bar(xk + 0.2, kinds["SPL (%)"].fillna(0), 0.4, label="SPL (%)")
        a1.set_xticks(xk, list(kinds["kind"]), fontsize=7)
        a1.set_ylim(0, 105)
        a1.legend(fontsize=6)
        a1.set_title("GOAT: SR and SPL per goal kind (over subgoals)", fontsize=8)
        for col in ("retrieval followed (%)", "top node from earlier subgoals (%)"):
            a2.plot(index["subgoal"], index[col], "o-", label=col)
        a2.set_xticks(list(index["subgoal"]))
        a2.set_ylim(-5, 105)
        a2.set_xlabel("subgoal index", fontsize=7)
        a2.legend(fontsize=6)
        a2.set_title("GOAT: retrieval per subgoal index", fontsize=8)
        fig.tight_layout()
        out.append(("plot-goat", "GOAT per goal kind and subgoal index", _svg(fig)))
    return out


def _fmt(value: Any, digits: int = 3) -> str:
    value = _clean(value)
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def _cell(value: Any, text: str | None = None, cls: str = "", digits: int = 3) -> str:
    v = _clean(value)
    data = "" if v is None else html.escape(json.dumps(v, default=str), quote=True)
    attr = f' class="{cls}"' if cls else ""
    return f'<td{attr} data-v="{data}">{html.escape(text if text is not None else _fmt(v, digits))}</td>'


def _table(frame: pd.DataFrame, table_id: str, digits: int = 1) -> str:
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in frame.columns)
    body = "".join("<tr>" + "".join(_cell(v, _fmt(v, digits)) for v in r) + "</tr>"
                   for r in frame.itertuples(index=False))
    return f'<table id="{table_id}"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


def _episode_table(rows: pd.DataFrame, paths: list[str | None], thumbs: list[str | None],
                   by: Sequence[str], replays: dict[str, dict[str, Any]] | None,
                   changes: dict[str, dict[str, Any]] | None) -> str:
    heads = ["trajectory", "log", "group", "outcome", "success", "SPL", "AORI paper",
             "AORI position", "steps", "stuck spells", "first target visible"]
    if replays is not None:
        heads.append("replay diverged at step")
    if changes is not None:
        heads.append("actions changed from step")
    heads.append("open it")
    out = ['<table id="episodes" class="sortable"><thead><tr>'
           + "".join(f"<th>{h}</th>" for h in heads) + "</tr></thead><tbody>"]
    for (_, r), path, thumb in zip(rows.iterrows(), paths, thumbs, strict=True):
        name = str(r["log"])
        success = _clean(r.get("success"))
        goat = r.get("task_kind") == "goat"
        outcome = ("-" if success is None else
                   f"{100 * float(success):.0f}% of subgoals" if goat else
                   "success" if success else "failed")
        stop = _clean(r.get("stop_reason"))
        if stop:
            outcome += f" ({stop})"
        cls = "ok" if success and float(success) >= 1 else "fail"
        img = (f'<img class="thumb" alt="trajectory of {html.escape(name)}" '
               f'src="data:image/svg+xml;base64,{thumb}">' if thumb else "no trajectory")
        cells = [f"<td>{img}</td>", _cell(name), _cell(_label(r, by)),
                 f'<td class="{cls}" data-v="{html.escape(json.dumps(outcome))}">'
                 f"{html.escape(outcome)}</td>",
                 _cell(success), _cell(r.get("spl")), _cell(r.get("aori_paper")),
                 _cell(r.get("aori_position")), _cell(r.get("steps"), digits=0),
                 _cell(r.get("stuck_spells"), digits=0),
                 _cell(r.get("first_target_visible_step"), digits=0)]
        row_cls = ""
        if replays is not None:
            verdict = replays.get(name)
            if verdict is None:
                cells.append(_cell(None, "not replayed"))
            elif verdict["ok"]:
                cells.append(_cell(None, "matched", "ok"))
            else:
                row_cls = ' class="diverged"'
                step = verdict["step"]
                text = f"step {step}: {verdict['field']}" if step is not None else "diverged"
                cells.append(f'<td class="diverged" data-v="{"" if step is None else step}" '
                             f'title="{html.escape(verdict["text"], quote=True)}">'
                             f"{html.escape(text)}</td>")
        if changes is not None:
            ch = changes.get(name)
            if ch is None:
                cells.append(_cell(None, "baseline" if name in changes.get("", {}) else "-"))
            elif ch["actions_changed"]:
                cells.append(_cell(ch["first_changed_step"], f"{ch['first_changed_step']} "
                                   f"(vs {ch['baseline_log']})", "changed"))
            else:
                cells.append(_cell(None, "unchanged"))
        cmd = f"doraemon view {shlex.quote(path)} --web" if path else "-"
        cells.append(f'<td><code class="cmd">{html.escape(cmd)}</code></td>')
        out.append(f"<tr{row_cls}>" + "".join(cells) + "</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def build_report(inputs: Inputs, *, by: Sequence[str], action_changes: bool = False,
                 paper_aori: bool = True, title: str = "doraemon report",
                 progress: Callable[[int], Any] | None = None) -> Report:
    """The page over ``inputs``; ``progress(n)`` is called as logs are evaluated."""
    skipped: list[tuple[str, str]] = []
    rows_list: list[dict[str, Any]] = []
    paths: list[str] = []
    thumbs: list[str] = []
    for p in inputs.logs:
        try:
            row, res, meta = evaluate_row(p, paper_aori=paper_aori)
        except DoraemonError as exc:
            skipped.append((str(p), str(exc)))
        else:
            rows_list.append(row)
            paths.append(str(p))
            svg = trajectory_svg(res.get("path_xy", []), meta.house, meta.goal_ids)
            thumbs.append(base64.b64encode(svg.encode()).decode())
        if progress:
            progress(1)
    frames = []
    if rows_list:
        frames.append(fill_setting_columns(pd.DataFrame(rows_list), paths))
    sweeps: list[tuple[Path, pd.DataFrame]] = []
    table_rows = 0
    for t in inputs.tables:
        try:
            table = pd.read_parquet(t)
        except (OSError, ValueError) as exc:
            skipped.append((str(t), f"not a readable Parquet table ({exc})"))
            continue
        if "overrides" in table.columns:
            sweeps.append((t, table))
        elif {"log", "success", "spl"} <= set(table.columns):
            frames.append(table)
            table_rows += len(table)
        else:
            skipped.append((str(t), "neither an eval table (log, success, spl) nor a sweep "
                                    "table (overrides)"))
    if not frames and not sweeps:
        raise InputError(f"none of the {len(inputs.logs) + len(inputs.tables)} inputs could be "
                         "read" + (f"; {skipped[0][1]}" if len(skipped) == 1 else ""))
    replays: dict[str, dict[str, Any]] | None = None
    if inputs.replays:
        replays = {}
        for r in inputs.replays:
            replays.update(read_replay(r))
    rows = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
    all_paths: list[str | None] = [*paths, *([None] * table_rows)]
    all_thumbs: list[str | None] = [*thumbs, *([None] * table_rows)]
    body: dict[str, str] = {}  # section -> its HTML, shown in SECTIONS' order
    if not rows.empty:
        body["summary"] = _summary_section(rows, by)
        goat_paths = [p for p, r in zip(paths, rows_list, strict=True)
                      if r.get("task_kind") == "goat"]
        subgoals = None
        if goat_paths:
            from evaluators.subgoals import subgoal_table

            subgoals = subgoal_table(goat_paths)
        body["plots"] = ('<h2>Plots</h2><div class="plots">' + "".join(
            f'<figure class="plot" id="{pid}"><figcaption>{html.escape(cap)}</figcaption>'
            f"{svg}</figure>" for pid, cap, svg in plots(rows, by, subgoals)) + "</div>")
        if subgoals is not None:
            from evaluators.subgoals import by_subgoal_index, kind_summary

            body["goat"] = ("<h2>GOAT subgoals</h2><p>SR and SPL over subgoals per goal kind "
                        "(an instance goal succeeds only at that instance):</p>"
                        + _table(kind_summary(subgoals), "goat-kinds")
                        + "<p>Per subgoal index:</p>"
                        + _table(by_subgoal_index(subgoals), "goat-index"))
    changes: dict[str, dict[str, Any]] | None = None
    if action_changes and paths:
        from evaluators.changes import action_changes as count_changes
        from evaluators.changes import episode_changes

        per = episode_changes(paths)
        changes = {r["log"]: r for r in per}
        changes[""] = {r["baseline_log"]: True for r in per}  # the baselines' own rows
        counts = count_changes(paths)
        body["changes"] = ('<h2>Action changes</h2><table id="action-changes"><thead><tr><th>setting'
                     "</th><th>baseline</th><th>episodes</th><th>actions changed</th>"
                     "<th>Exec prompts changed</th><th>changed episodes (from step)</th>"
                     "</tr></thead><tbody>" + "".join(
                         f"<tr><td>{html.escape(c['setting'])}</td>"
                         f"<td>{html.escape(c['baseline'])}</td><td>{c['episodes']}</td>"
                         f"<td>{c['actions_changed']}</td><td>{c['exec_prompts_changed']}</td>"
                         "<td>" + html.escape(", ".join(
                             f"{r['log']} ({r['first_changed_step']})" for r in per
                             if r["setting"] == c["setting"] and r["actions_changed"]) or "none")
                         + "</td></tr>" for c in counts) + "</tbody></table>"
                     if counts else "<h2>Action changes</h2><p>Every log has the same setting: "
                     "nothing to compare.</p>")
    if replays is not None:
        bad = [(k, v) for k, v in replays.items() if not v["ok"]]
        body["replay"] = ('<h2>Replay</h2><p id="replay-summary">'
                    f"{len(replays)} logs replayed, {len(bad)} diverged"
                    + (": " + ", ".join(f"{html.escape(k)} at step {v['step']}" for k, v in bad)
                       if bad else "") + "</p>")
    for t, table in sweeps:
        body[f"sweep {t}"] = (f"<h2>Sweep {html.escape(t.name)}</h2><p>{table['log'].nunique()} logs x "
                    f"{table['overrides'].nunique()} settings, means per setting:</p>"
                    + _table(sweep_summary(table), f"sweep-{t.stem}", 3))
    if not rows.empty:
        body["episodes"] = ('<h2>Episodes</h2><p><input id="filter" type="search" placeholder="filter '
                    'episodes (any text in the row)" size="40"> <span id="shown"></span> '
                    "Click a heading to sort.</p>"
                    + _episode_table(rows, all_paths, all_thumbs, by, replays, changes))
    if skipped:
        body["skipped"] = ('<h2>Skipped inputs</h2><ul id="skipped">' + "".join(
            f"<li><code>{html.escape(p)}</code>: {html.escape(why)}</li>" for p, why in skipped)
            + "</ul>")
    n = len(rows)
    page = _PAGE.format(title=html.escape(title), style=_STYLE, script=_SCRIPT,
                        intro=html.escape(f"{n} episodes from {len(paths)} logs"
                                          + (f" and {table_rows} table rows" if table_rows else "")
                                          + (f", grouped by {', '.join(by)}" if by else "")
                                          + (f"; {len(skipped)} inputs skipped" if skipped else "")),
                        body="".join(body[k] for k in sorted(body, key=_section_rank)))
    return Report(page, n, skipped)


SECTIONS = ("skipped", "summary", "replay", "plots", "goat", "episodes", "changes", "sweep")


def _section_rank(name: str) -> int:
    return SECTIONS.index(name.split(" ")[0])


def _summary_section(rows: pd.DataFrame, by: Sequence[str]) -> str:
    summary = summarise(rows, by)
    diffs = differences(rows, by)
    backends = rows["vlm_backend"].fillna("unknown").astype(str).value_counts().sort_index() \
        if "vlm_backend" in rows else pd.Series(dtype=int)
    parts = ["<h2>Summary</h2>", '<p id="backends">VLM backend: ' + html.escape(", ".join(
        f"{b} ({n} episodes)" for b, n in backends.items()) or "unknown") + "</p>",
        _table(summary, "summary")]
    if diffs:
        frame = pd.DataFrame([{"group": "/".join(map(str, d["to"])) if isinstance(d["to"], tuple)
                               else str(d["to"]), "metric": d["metric"],
                               "difference": d["difference"],
                               "95% CI": f"[{d['ci_low']:+.1f}, {d['ci_high']:+.1f}]"}
                              for d in diffs])
        first = diffs[0]["from"]
        base = "/".join(map(str, first)) if isinstance(first, tuple) else str(first)
        parts.append(f"<p>Differences against the first group ({html.escape(base)}), bootstrap "
                     f"95% intervals (seed {BOOTSTRAP_SEED}, {BOOTSTRAP_SAMPLES} resamples):</p>"
                     + _table(frame, "differences"))
    parts.append('<ul class="notes">' + "".join(f"<li>{html.escape(n)}</li>"
                                                 for n in table_notes(rows)) + "</ul>")
    heads = ", ".join(h for _, h, _ in SUMMARY_METRICS)
    parts.append(f"<p class='small'>Columns: {html.escape(heads)}, the SR and SPL intervals; "
                 "the same numbers as <code>doraemon eval</code> prints.</p>")
    return "".join(parts)


_STYLE = """
body{font:14px/1.4 system-ui,sans-serif;margin:1.5em;color:#222;max-width:1500px}
h1{font-size:1.5em}h2{font-size:1.2em;margin-top:1.6em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;margin:.5em 0}th,td{border:1px solid #ddd;padding:2px 6px;
text-align:left;vertical-align:middle}th{background:#f3f3f3}
table.sortable th{cursor:pointer}table.sortable th:after{content:" \\2195";color:#aaa}
td.ok{color:#17702a}td.fail{color:#a11}tr.diverged td{background:#fff1f0}
td.diverged{font-weight:bold;color:#a11}td.changed{color:#8a5a00;font-weight:bold}
.plots{display:flex;flex-wrap:wrap;gap:1em}figure{margin:0}figcaption{font-weight:bold}
figure svg{max-width:100%;height:auto}img.thumb{width:120px;display:block}
code.cmd{font-size:12px;user-select:all}.notes,.small{font-size:12px;color:#555}
"""

_SCRIPT = """
(function(){
  var table=document.getElementById('episodes'); if(!table){return;}
  var body=table.tBodies[0], filter=document.getElementById('filter'),
      shown=document.getElementById('shown');
  function count(){var n=0;for(var r of body.rows){if(r.style.display!=='none'){n++;}}
    shown.textContent=n+' of '+body.rows.length+' episodes';}
  function key(td){var v=td.getAttribute('data-v');if(v===null||v===''){return null;}
    try{return JSON.parse(v);}catch(e){return v;}}
  Array.prototype.forEach.call(table.tHead.rows[0].cells,function(th,i){
    var up=true;
    th.addEventListener('click',function(){
      var rows=Array.prototype.slice.call(body.rows);
      rows.sort(function(a,b){var x=key(a.cells[i]),y=key(b.cells[i]);
        if(x===y){return 0;}if(x===null){return 1;}if(y===null){return -1;}
        var r=(typeof x==='number'&&typeof y==='number')?x-y:String(x).localeCompare(String(y));
        return up?r:-r;});
      up=!up; rows.forEach(function(r){body.appendChild(r);});
    });
  });
  filter.addEventListener('input',function(){var q=filter.value.toLowerCase();
    for(var r of body.rows){r.style.display=r.textContent.toLowerCase().indexOf(q)<0?'none':'';}
    count();});
  count();
})();
"""

_PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta http-equiv="Content-Security-Policy" content="default-src 'none'; img-src data:; \
style-src 'unsafe-inline'; script-src 'unsafe-inline'">
<title>{title}</title><style>{style}</style></head>
<body><h1>{title}</h1><p id="intro">{intro}</p>{body}
<script>{script}</script></body></html>
"""

