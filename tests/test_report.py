"""``doraemon report``: one self-contained HTML page, opened in headless Chromium with the
network off; its numbers are ``doraemon eval``'s; a replay report marks the divergent
episode; bad input follows the CLI's error table.

The browser tests skip, saying why, where Chromium is missing (``.ci/run`` installs it).
"""

from __future__ import annotations

import html
import importlib.util
import json
import re
import sys
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import pytest

from doraemon_replay.cli.main import main
from doraemon_replay.log import schema as topics

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from log_surgery import edit_first, load  # noqa: E402

TINY = ["--set", "sim.width=160", "--set", "sim.height=90", "--max-steps", "8"]


def _page_module() -> Any:
    spec = importlib.util.spec_from_file_location(
        "report_page", ROOT / "docs" / "screenshots" / "report_page.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


page = _page_module()
needs_browser = pytest.mark.skipif(page.missing() is not None,
                                   reason=f"no headless browser: {page.missing()}")


@pytest.fixture(scope="module")
def ablation(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ablation")
    assert main(["record", "--house-seeds", "1-5", "--episodes", "1", "--out", str(out),
                 "--grid", "ablation.dorsal_stream=true,false", *TINY]) == 0
    assert len(list(out.glob("*.mcap"))) == 10
    return out


@pytest.fixture(scope="module")
def goat(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("goat")
    assert main(["record", "--task", "goat", "--subgoals", "2", "--house-seed", "1",
                 "--episodes", "1", "--out", str(out), *TINY]) == 0
    return out


class Tables(HTMLParser):
    """Every table with an id: its rows of (text, data-v) cells."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: dict[str, list[list[tuple[str, str | None]]]] = {}
        self.heads: dict[str, list[str]] = {}
        self._table: str | None = None
        self._cell: list[str] | None = None
        self._v: str | None = None
        self._in_head = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        if tag == "table" and a.get("id"):
            self._table = a["id"]
            self.tables[self._table], self.heads[self._table] = [], []
        elif self._table and tag == "thead":
            self._in_head = True
        elif self._table and tag == "tbody":
            self._in_head = False
        elif self._table and tag == "tr" and not self._in_head:
            self.tables[self._table].append([])
        elif self._table and tag in ("td", "th"):
            self._cell, self._v = [], a.get("data-v")

    def handle_data(self, data: str) -> None:
        if self._cell is not None:
            self._cell.append(data)

    def handle_endtag(self, tag: str) -> None:
        if tag in ("td", "th") and self._cell is not None and self._table:
            text = "".join(self._cell).strip()
            if self._in_head:
                self.heads[self._table].append(text)
            else:
                self.tables[self._table][-1].append((text, self._v))
            self._cell = None
        elif tag == "table":
            self._table = None


def tables(path: Path) -> Tables:
    t = Tables()
    t.feed(path.read_text(encoding="utf-8"))
    return t


def assert_offline(text: str) -> None:
    assert not re.search(r"""(src|href)\s*=\s*["']?\s*(https?:)?//""", text, re.I)
    assert not re.search(r"url\(\s*['\"]?https?:", text, re.I)
    assert "<link" not in text  # no stylesheet or preload from anywhere
    assert "default-src 'none'" in text  # and the page's policy forbids fetching anything


def assert_drawn(report: dict[str, Any], groups: int, plots: set[str], episodes: int) -> None:
    assert report["errors"] == [], report["errors"]
    summary = report["tables"]["summary"]
    assert len(summary) == groups
    for row in summary:
        assert sum(bool(re.fullmatch(r"\[\d+, \d+\]", c)) for c in row) == 2, row  # SR, SPL CI
    assert {p["id"] for p in report["plots"]} == plots
    for p in report["plots"]:
        assert p["elements"] > 20 and p["width"] > 100 and p["height"] > 100, p
    assert len(report["thumbs"]) == episodes
    for t in report["thumbs"]:
        assert t["complete"] and t["width"] > 0 and t["height"] > 0, t


@needs_browser
def test_the_checker_sees_errors_and_broken_images(tmp_path):
    bad = tmp_path / "bad.html"
    bad.write_text("<!DOCTYPE html><html><head></head><body><table id='summary'><tbody></tbody>"
                   "</table><img alt='x' src='http://example.invalid/x.png'>"
                   "<script>console.error('boom'); undefinedName();</script></body></html>")
    report = page.check(bad)
    assert any("boom" in e for e in report["errors"])
    assert any("undefinedName" in e for e in report["errors"])
    assert report["thumbs"] == [{"alt": "x", "complete": True, "width": 0, "height": 0}]


@needs_browser
def test_an_ablation_report_opens_offline_with_every_table_plot_and_thumbnail(ablation, tmp_path,
                                                                               capsys):
    out = tmp_path / "report.html"
    assert main(["report", str(ablation), "--by", "ablation.dorsal_stream", "--action-changes",
                 "--out", str(out)]) == 0
    assert "wrote the report (10 episodes" in capsys.readouterr().out
    text = out.read_text(encoding="utf-8")
    assert_offline(text)
    assert "standin:perfect" in text and "AORI paper" in text and "AORI position" in text
    report = page.check(out)
    assert_drawn(report, 2, {"plot-sr-spl", "plot-distributions"}, 10)
    assert [r[0] for r in report["tables"]["summary"]] == ["False", "True"]
    assert len(report["tables"]["differences"]) == 6  # every metric against the first group
    steps = [int(s) for s in report["sorted_steps"]]
    assert steps == sorted(steps) and len(steps) == 10  # a click on the heading sorted them
    assert report["filtered"] == 1 and report["shown"] == "1 of 10 episodes"
    changes = report["tables"]["action-changes"]
    assert changes[0][0] == "ablation.dorsal_stream=False" and changes[0][2] == "5"
    from evaluators.changes import episode_changes

    moved = [r for r in episode_changes(sorted(ablation.glob("*.mcap"))) if r["actions_changed"]]
    assert int(changes[0][3]) == len(moved)
    rows = {r[1]: r for r in report["tables"]["episodes"]}
    for r in moved:  # each changed episode names the first step whose action differs
        assert rows[r["log"]][-2].startswith(f"{r['first_changed_step']} (vs ")


@needs_browser
def test_a_goat_report_draws_per_kind_and_per_subgoal_plots(goat, tmp_path):
    out = tmp_path / "goat.html"
    assert main(["report", *map(str, goat.glob("*.mcap")), "--out", str(out)]) == 0
    assert_offline(out.read_text(encoding="utf-8"))
    report = page.check(out)
    assert_drawn(report, 1, {"plot-sr-spl", "plot-distributions", "plot-goat"}, 1)
    kinds = [r[0] for r in report["tables"]["goat-kinds"]]
    assert "all" in kinds and len(report["tables"]["goat-index"]) == 2


def _diverging_copy(src: Path, target: Path, step: int) -> Path:
    def later(record: dict[str, Any]) -> dict[str, Any]:
        record["decision"]["action"]["r"] = round(record["decision"]["action"]["r"] + 0.5, 4)
        return record

    return edit_first(load(src), target, topics.STEP, later, nth=step)


def test_a_replay_report_marks_the_divergent_episode_and_its_step(ablation, tmp_path):
    logs = sorted(ablation.glob("*.mcap"))[:3]
    edited = _diverging_copy(logs[0], tmp_path / "edited.mcap", 3)
    replayed = [edited, *logs[1:]]
    r_json, r_xml = tmp_path / "replay.json", tmp_path / "replay.xml"
    assert main(["replay", *map(str, replayed), "--report", str(r_json),
                 "--junit", str(r_xml)]) == 1
    first = next(r for r in json.loads(r_json.read_text()) if not r["ok"])["first_divergence"]
    assert first["step"] == 3
    for report_file in (r_json, r_xml):
        out = tmp_path / f"page_{report_file.suffix[1:]}.html"
        assert main(["report", *map(str, replayed), str(report_file), "--out", str(out)]) == 0
        t = tables(out)
        assert t.heads["episodes"][-2] == "replay diverged at step"
        marks = {row[1][0]: row[-2] for row in t.tables["episodes"]}
        assert marks["edited.mcap"] == (f"step 3: {first['field']}", "3")
        assert all(marks[p.name] == ("matched", "") for p in logs[1:])
        text = out.read_text(encoding="utf-8")
        assert '<tr class="diverged">' in text and text.count('<tr class="diverged">') == 1
        assert "1 diverged: edited.mcap at step 3" in html.unescape(text)


def _num(v: str | None) -> Any:
    return None if v in (None, "") else json.loads(v)


def test_the_page_numbers_are_eval_json(ablation, tmp_path, capsys):
    logs = sorted(map(str, ablation.glob("*.mcap")))
    assert main(["eval", *logs, "--json", "--by", "ablation.dorsal_stream"]) == 0
    captured = capsys.readouterr()
    rows = {r["log"]: r for r in json.loads(captured.out)}
    out = tmp_path / "report.html"
    assert main(["report", *logs, "--by", "ablation.dorsal_stream", "--out", str(out)]) == 0
    t = tables(out)
    heads = t.heads["episodes"]
    columns = {"success": "success", "SPL": "spl", "AORI paper": "aori_paper",
               "AORI position": "aori_position", "steps": "steps",
               "stuck spells": "stuck_spells", "first target visible": "first_target_visible_step"}
    assert len(t.tables["episodes"]) == len(rows) == 10
    for row in t.tables["episodes"]:
        want = rows[row[heads.index("log")][0]]
        for head, key in columns.items():
            assert _num(row[heads.index(head)][1]) == want[key], (head, want["log"])
    # the summary rows as eval printed them (its table goes to stderr with --json)
    printed = captured.err
    for row in t.tables["summary"]:
        pattern = r"\s+".join(re.escape(text) for text, _ in row)
        assert re.search(pattern, printed), (row, printed)
    summary_heads = t.heads["summary"]
    for row in t.tables["summary"]:
        group = [r for r in rows.values() if str(r["ablation.dorsal_stream"]) == row[0][0]]
        sr = _num(row[summary_heads.index("SR (%)")][1])
        assert sr == pytest.approx(100 * sum(r["success"] for r in group) / len(group))


def test_an_eval_table_and_a_sweep_table_are_read_too(ablation, tmp_path):
    logs = sorted(map(str, ablation.glob("*.mcap")))
    table = tmp_path / "rows.parquet"
    assert main(["eval", *logs[:4], "--out", str(table)]) == 0
    sweep = tmp_path / "sweep.parquet"
    assert main(["sweep", *logs[:2], "--grid", "retrieval.top_k=4,8", "--out", str(sweep)]) == 0
    out = tmp_path / "report.html"
    assert main(["report", *logs[4:6], str(table), str(sweep), "--out", str(out)]) == 0
    t = tables(out)
    assert len(t.tables["episodes"]) == 6
    assert sum(r[0][0] == "no trajectory" for r in t.tables["episodes"]) == 4  # table rows
    assert any(k.startswith("sweep-") and len(v) == 2 for k, v in t.tables.items())


def test_bad_input_follows_the_error_table(ablation, tmp_path, capsys):
    logs = sorted(map(str, ablation.glob("*.mcap")))[:2]
    with pytest.raises(SystemExit) as exc:  # no input at all: argparse's usage error
        main(["report", "--out", str(tmp_path / "r.html")])
    assert exc.value.code == 2
    assert main(["report", str(tmp_path / "r.json"), "--out", str(tmp_path / "r.html")]) == 2
    assert "name at least one log" in capsys.readouterr().err

    notes = tmp_path / "notes.txt"
    notes.write_text("not an input")
    assert main(["report", *logs, str(notes), "--out", str(tmp_path / "r.html")]) == 2
    assert "not a log (.mcap)" in capsys.readouterr().err
    bad_replay = tmp_path / "replay.json"
    bad_replay.write_text('{"not": "a list"}')
    assert main(["report", *logs, str(bad_replay), "--out", str(tmp_path / "r.html")]) == 3
    assert "not a replay --report JSON" in capsys.readouterr().err
    assert not (tmp_path / "r.html").exists()

    broken = tmp_path / "broken.mcap"
    broken.write_bytes(b"not an mcap file")
    out = tmp_path / "r.html"
    assert main(["report", *logs, str(broken), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert f"skipped {broken}:" in err
    skipped = out.read_text(encoding="utf-8")
    assert 'id="skipped"' in skipped and "broken.mcap" in skipped
    assert len(tables(out).tables["episodes"]) == 2

    assert main(["report", str(broken), "--out", str(tmp_path / "none.html")]) == 3
    assert "none of the 1 inputs could be read" in capsys.readouterr().err
    assert not (tmp_path / "none.html").exists()

    before = out.read_bytes()
    assert main(["report", *logs, "--out", str(out)]) == 3  # exists: needs --force
    assert "--force" in capsys.readouterr().err and out.read_bytes() == before
    assert main(["report", *logs, "--out", str(out), "--force"]) == 0
    assert out.read_bytes() != before  # the broken log is no longer listed

    copy = tmp_path / "in.mcap"
    copy.write_bytes(Path(logs[0]).read_bytes())
    assert main(["report", str(copy), "--out", str(copy), "--force"]) == 3  # an input
    assert copy.read_bytes() == Path(logs[0]).read_bytes()
    assert not list(tmp_path.glob("*.partial"))


@needs_browser
def test_the_stand_ins_injected_errors_are_drawn_when_it_injected_any(tmp_path):
    golden = sorted((ROOT / "fixtures" / "golden").glob("*.mcap"))  # one noisy stand-in log
    out = tmp_path / "golden.html"
    assert main(["report", *map(str, golden), "--by", "vlm_backend", "--out", str(out)]) == 0
    text = out.read_text(encoding="utf-8")
    assert_offline(text)
    assert len(text) < 60_000 * len(golden)  # thumbnails sized for 100 logs under 5 MB
    report = page.check(out)
    # the goldens hold one GOAT log: its subgoal plot is drawn too
    assert_drawn(report, 2, {"plot-sr-spl", "plot-distributions", "plot-injected", "plot-goat"},
                 len(golden))
    assert [r[0] for r in report["tables"]["summary"]] == ["standin:noisy", "standin:perfect"]
    assert "standin:noisy (1 episodes)" in text and \
        f"standin:perfect ({len(golden) - 1} episodes)" in text
    perfect = tmp_path / "perfect.html"  # the perfect profile injects nothing: no plot
    assert main(["report", str(golden[0]), "--out", str(perfect)]) == 0
    assert 'id="plot-injected"' not in perfect.read_text(encoding="utf-8")
