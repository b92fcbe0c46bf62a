"""Golden logs in users' CI: replay --junit / --format github, the pytest plugin, golden refresh.

The goldens here are recorded fresh by the tests (short episodes at 160x90),
so nothing depends on which logs ``fixtures/golden`` holds.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from doraemon_replay.agent import retrieval as retrieval_module
from doraemon_replay.cli.main import main
from doraemon_replay.log.reader import EpisodeLog

ROOT = Path(__file__).resolve().parents[1]
XSD = ROOT / "tests" / "data" / "junit-10.xsd"
EPISODES = ((3, 1), (5, 1), (9, 1))  # (house seed, episode index): three different targets
PLUGIN = "doraemon_replay.testing.pytest_plugin"


@pytest.fixture(scope="module")
def goldens(tmp_path_factory) -> list[Path]:
    """Three short sim goldens recorded with today's code (so they replay exactly)."""
    from doraemon_replay.config import Config, apply_overrides
    from recorders.sim_record import RecordJob, record_new

    out = tmp_path_factory.mktemp("recorded")
    config = apply_overrides(Config(), ["sim.width=160", "sim.height=90", "sim.max_steps=6"])
    paths = []
    for house, index in EPISODES:
        paths.append(Path(record_new(RecordJob(house, index, str(out), config.to_dict())).path))
    return paths


@pytest.fixture()
def golden_dir(tmp_path, goldens) -> Path:
    d = tmp_path / "goldens"
    d.mkdir()
    for p in goldens:
        shutil.copy2(p, d / p.name)
    return d


def category_of(path: Path) -> str:
    with EpisodeLog(path) as log:
        return str(log.metadata["task"]["category"])


def patch_retrieval_for(monkeypatch, category: str | None) -> None:
    """A deliberate code change: a heavier semantic weight (only for ``category``'s task)."""
    real = retrieval_module.score

    def changed(node, node_id, level, q, cfg):
        if category is None or (q.keywords and q.keywords[0] == category):
            cfg = dataclasses.replace(cfg, w_sem=cfg.w_sem + 0.1)
        return real(node, node_id, level, q, cfg)

    monkeypatch.setattr(retrieval_module, "score", changed)


def nudge_action(decision: dict) -> None:
    decision["action"]["theta"] += 1e-9  # a float a hair off: only a tolerance lets it pass


def edit_one_decision(src: Path, dst: Path, step: int = 1, edit=None) -> None:
    """A copy of ``src`` whose logged decision at ``step`` is changed (an edited golden): the
    choice, unless ``edit`` changes something else."""
    with src.open("rb") as fin, dst.open("wb") as fout:
        reader = make_reader(fin)
        w = Writer(fout)
        w.start()
        for m in reader.iter_metadata():
            w.add_metadata(m.name, m.metadata)
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            data = msg.data
            if channel.topic == "/doraemon/step":
                rec = json.loads(data)
                if rec["step"] == step:
                    if edit is None:
                        rec["decision"]["chosen"] = 999  # valid by the schema, not what the agent chose
                    else:
                        edit(rec["decision"])
                    data = json.dumps(rec).encode()
            if schema.id not in schema_ids:
                schema_ids[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channel_ids:
                channel_ids[channel.id] = w.register_channel(channel.topic,
                                                             channel.message_encoding,
                                                             schema_ids[schema.id])
            w.add_message(channel_ids[channel.id], msg.log_time, data, msg.publish_time)
        w.finish()


def tree_digest(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def run_pytest(cwd: Path, *args: str, pythonpath: tuple[str, ...] = ()) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([*pythonpath, str(ROOT)])
    env.pop("PYTEST_ADDOPTS", None)
    env["COLUMNS"] = "300"  # the short summary line uncut
    env.pop("PYTEST_XDIST_WORKER", None)
    return subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", *args],
                          cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


# --- doraemon replay --junit / --format github -------------------------------------------------


def test_junit_report_validates_and_fails_exactly_the_changed_log(golden_dir, tmp_path,
                                                                  monkeypatch, capsys):
    import xmlschema

    logs = sorted(golden_dir.glob("*.mcap"))
    target = logs[0]
    category = category_of(target)
    same_task = {p.name for p in logs if category_of(p) == category}
    assert len(same_task) < len(logs)  # the change must leave some logs alone
    schema = xmlschema.XMLSchema(XSD)

    clean = tmp_path / "clean.xml"
    assert main(["replay", *map(str, logs), "--junit", str(clean)]) == 0
    schema.validate(clean)

    patch_retrieval_for(monkeypatch, category)
    report = tmp_path / "junit.xml"
    capsys.readouterr()
    assert main(["replay", *map(str, logs), "--junit", str(report)]) == 1
    printed = capsys.readouterr().out
    schema.validate(report)
    suite = ET.parse(report).getroot().find("testsuite")
    assert suite is not None
    assert suite.get("tests") == str(len(logs)) and suite.get("failures") == str(len(same_task))
    cases = {c.get("name"): c for c in suite.iter("testcase")}
    assert set(cases) == {p.name for p in logs}  # one case per log, named by its file
    for name, case in cases.items():
        with EpisodeLog(golden_dir / name) as log:
            meta = log.metadata
        assert case.get("classname") == f"house{meta['seeds']['house_seed']}." \
                                         f"{meta['task']['category']}"
        assert float(case.get("time")) >= 0.0
        failure = case.find("failure")
        if name in same_task:
            assert failure is not None
            assert failure.get("message", "").startswith("step ")
            assert "retrieval.ranked[0].score differs" in failure.get("message", "")
            assert "Relevant memory" in (failure.text or "")  # the whole report is the body
            assert failure.get("message") in printed  # the same report the terminal shows
        else:
            assert failure is None and case.find("error") is None


def test_junit_marks_an_unreadable_log_as_an_error(golden_dir, tmp_path):
    import xmlschema

    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"junk")
    report = tmp_path / "junit.xml"
    logs = sorted(golden_dir.glob("*.mcap"))[:1]
    assert main(["replay", str(logs[0]), str(junk), "--junit", str(report)]) == 3
    xmlschema.XMLSchema(XSD).validate(report)
    cases = {c.get("name"): c for c in ET.parse(report).getroot().iter("testcase")}
    error = cases["junk.mcap"].find("error")
    assert error is not None and "not an MCAP file" in error.get("message", "")


def test_github_format_prints_one_annotation_per_diverged_log(golden_dir, monkeypatch, capsys):
    logs = sorted(golden_dir.glob("*.mcap"))
    edited = logs[1]
    edit_one_decision(logs[1], golden_dir / "edited.tmp")
    (golden_dir / "edited.tmp").replace(edited)
    assert main(["replay", *map(str, logs), "--format", "github"]) == 1
    out = capsys.readouterr().out.splitlines()
    annotations = [line for line in out if line.startswith("::error ")]
    assert len(annotations) == 1
    line = annotations[0]
    assert line.startswith(f"::error file={str(edited).replace(':', '%3A')},"
                           "title=replay diverged at step 1::")
    assert "step 1: chosen differs" in line and "\n" not in line
    assert main(["replay", str(logs[0]), "--format", "github", "--set", "stuck.window=5"]) == 2


# --- the pytest plugin ------------------------------------------------------------------------


def test_plugin_collects_passes_and_fails_an_edited_log(golden_dir, tmp_path):
    names = sorted(p.name for p in golden_dir.glob("*.mcap"))
    res = run_pytest(tmp_path, "-p", PLUGIN, "--doraemon-golden", "goldens", "-v")
    assert res.returncode == 0, res.stdout + res.stderr
    for name in names:
        assert f"goldens/{name}::strict_replay PASSED" in res.stdout
    assert "3 passed" in res.stdout

    edited = golden_dir / names[2]
    edit_one_decision(edited, tmp_path / "edited.mcap")
    (tmp_path / "edited.mcap").replace(edited)
    res = run_pytest(tmp_path, "-p", PLUGIN, "--doraemon-golden", "goldens")
    assert res.returncode == 1, res.stdout + res.stderr
    assert "1 failed, 2 passed" in res.stdout
    assert f"{edited}: 1 step matched before this one" in res.stdout
    assert "strict_replay - step 1: chosen differs" in res.stdout  # the short summary line
    assert "step 1: chosen differs: logged 999, replayed" in res.stdout
    assert "doraemon golden refresh" in res.stdout
    # The failure text is the report, not a traceback through the plugin.
    assert "Traceback" not in res.stdout and "pytest_plugin.py" not in res.stdout
    assert "def runtest" not in res.stdout


def test_plugin_selects_logs_by_name_and_runs_under_xdist(golden_dir, tmp_path):
    names = sorted(p.name for p in golden_dir.glob("*.mcap"))
    stem = names[1].removesuffix(".mcap")
    res = run_pytest(tmp_path, "-p", PLUGIN, "--doraemon-golden", "goldens", "-k", stem)
    assert res.returncode == 0 and "1 passed, 2 deselected" in res.stdout, res.stdout
    res = run_pytest(tmp_path, "-p", PLUGIN, "--doraemon-golden", "goldens", "-n", "2")
    assert res.returncode == 0, res.stdout + res.stderr
    assert "2 workers" in res.stdout and "3 passed" in res.stdout


def test_plugin_ini_option_collects_only_without_path_arguments(golden_dir, tmp_path):
    (tmp_path / "pytest.ini").write_text(f"[pytest]\naddopts = -p {PLUGIN}\n"
                                         "doraemon_golden = goldens\n")
    (tmp_path / "test_own.py").write_text("def test_own():\n    assert True\n")
    res = run_pytest(tmp_path)
    assert res.returncode == 0 and "4 passed" in res.stdout, res.stdout + res.stderr
    res = run_pytest(tmp_path, "test_own.py")
    assert res.returncode == 0 and "1 passed" in res.stdout, res.stdout
    res = run_pytest(tmp_path, ".")  # a path holding the golden folder collects it too
    assert res.returncode == 0 and "4 passed" in res.stdout, res.stdout


def test_plugin_tolerance_option(golden_dir, tmp_path):
    log = sorted(golden_dir.glob("*.mcap"))[0]
    edit_one_decision(log, tmp_path / "nudged.mcap", step=0, edit=nudge_action)
    (tmp_path / "nudged.mcap").replace(log)
    res = run_pytest(tmp_path, "-p", PLUGIN, "--doraemon-golden", "goldens")
    assert res.returncode == 1 and "step 0: action.theta differs" in res.stdout, res.stdout
    res = run_pytest(tmp_path, "-p", PLUGIN, "--doraemon-golden", "goldens",
                     "--doraemon-golden-tolerance", "1e-6")
    assert res.returncode == 0 and "3 passed" in res.stdout, res.stdout


def test_plugin_refuses_a_golden_folder_without_logs(tmp_path):
    (tmp_path / "empty").mkdir()
    res = run_pytest(tmp_path, "-p", PLUGIN, "--doraemon-golden", "empty")
    assert res.returncode == 4  # pytest's usage error
    assert "holds no .mcap log" in res.stderr
    res = run_pytest(tmp_path, "-p", PLUGIN, "--doraemon-golden", "missing")
    assert res.returncode == 4 and "does not exist" in res.stderr


def test_the_entry_point_loads_the_plugin_once(golden_dir, tmp_path):
    """The pyproject's pytest11 entry point, as an installed distribution would declare it."""
    eps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"]["pytest11"]
    site = tmp_path / "site"
    info = site / "doraemon_replay_entry_point_check-0.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: doraemon-replay-entry-point-check"
                                   "\nVersion: 0.0\n")
    (info / "entry_points.txt").write_text(
        "[pytest11]\n" + "".join(f"{name} = {target}\n" for name, target in eps.items()))
    for extra in ((), ("-p", PLUGIN)):  # alone, and beside an explicit -p (the project's addopts)
        res = run_pytest(tmp_path, *extra, "--doraemon-golden", "goldens",
                         pythonpath=(str(site),))
        assert res.returncode == 0 and "3 passed" in res.stdout, res.stdout + res.stderr


def test_the_plugin_imports_nothing_heavy_until_asked(tmp_path):
    heavy = ("mcap", "numpy", "mujoco", "torch", "cv2", "doraemon_replay.replay.strict")
    code = (f"import sys, {PLUGIN}, doraemon_replay.testing\n"
            f"print(sorted(m for m in {heavy!r} if m in sys.modules))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=120)
    assert res.returncode == 0 and res.stdout.strip() == "[]", res.stdout + res.stderr
    (tmp_path / "test_light.py").write_text(
        "import sys\n\ndef test_light():\n"
        f"    assert not [m for m in {heavy!r} if m in sys.modules]\n")
    res = run_pytest(tmp_path, "-p", PLUGIN, "test_light.py")
    assert res.returncode == 0 and "1 passed" in res.stdout, res.stdout + res.stderr


def test_assert_replays(goldens, tmp_path):
    from doraemon_replay.testing import GoldenDiverged, assert_replays

    report = assert_replays(goldens[0])
    assert report.ok and report.matched == report.steps > 0
    edit_one_decision(goldens[0], tmp_path / "edited.mcap")
    with pytest.raises(AssertionError) as excinfo:
        assert_replays(tmp_path / "edited.mcap")
    assert isinstance(excinfo.value, GoldenDiverged)
    assert excinfo.value.report.first.step == 1
    assert "step 1: chosen differs" in str(excinfo.value)


# --- doraemon golden refresh ------------------------------------------------------------------


def test_refresh_shows_before_after_and_changes_nothing_until_accept(golden_dir, monkeypatch,
                                                                    capsys):
    before = tree_digest(golden_dir)
    patch_retrieval_for(monkeypatch, None)
    assert main(["golden", "refresh", str(golden_dir)]) == 0
    out = capsys.readouterr().out
    assert tree_digest(golden_dir) == before  # byte-identical until --accept
    header = out.splitlines()[0]
    for column in ("steps", "success", "SPL (%)", "AORI paper (%)", "AORI position (%)",
                   "first divergent step"):
        assert column in header
    staging = golden_dir.parent / "goldens.refresh"
    staged = sorted(p.name for p in staging.glob("*.mcap"))
    assert staged == sorted(before)  # the same names, outside DIR
    rows = {line.split()[0]: line for line in out.splitlines()[1:4]}
    assert set(rows) == set(before)
    assert all("re-recorded" in row for row in rows.values())
    # The heavier weight changes the first retrieval's scores: step 0 of every log.
    assert all(row.rstrip().endswith(" 0") for row in rows.values()), out
    assert "retrieval.ranked[0].score differs" in out
    new_bytes = {name: (staging / name).read_bytes() for name in staged}
    assert all(new_bytes[n] != (golden_dir / n).read_bytes() for n in staged)

    monkeypatch.undo()  # accepting takes what was reviewed, not a second re-recording
    assert main(["golden", "refresh", str(golden_dir), "--accept"]) == 0
    out = capsys.readouterr().out
    assert "accepting the logs staged" in out and "3 accepted" in out
    assert not staging.exists()
    for name in staged:
        assert (golden_dir / name).read_bytes() == new_bytes[name]
        kept = golden_dir / f"{name}.old"
        assert hashlib.sha256(kept.read_bytes()).hexdigest() == before[name]
    assert sorted(p.name for p in golden_dir.glob("*.mcap")) == sorted(before)


def test_accept_refreshes_again_when_the_goldens_changed(golden_dir, capsys):
    staging = golden_dir.parent / "elsewhere"
    assert main(["golden", "refresh", str(golden_dir), "--staging", str(staging)]) == 0
    out = capsys.readouterr().out
    assert out.count("none") == 3  # unchanged code: no divergent step anywhere
    first = sorted(golden_dir.glob("*.mcap"))[0]
    shutil.copy2(first, golden_dir / "extra.mcap")  # a new golden: the staging is stale
    assert main(["golden", "refresh", str(golden_dir), "--staging", str(staging),
                 "--accept"]) == 0
    out = capsys.readouterr().out
    assert "accepting the logs staged" not in out and "4 accepted" in out
    assert (golden_dir / "extra.mcap.old").exists()
    # A second accept keeps the first backup and takes the next free name.
    assert main(["golden", "refresh", str(golden_dir), "--staging", str(staging),
                 "--accept"]) == 0
    assert (golden_dir / "extra.mcap.old2").exists() and (golden_dir / "extra.mcap.old").exists()


def test_refresh_replays_a_robot_golden_and_refuses_bad_staging(tmp_path, capsys):
    from doraemon_replay.log.writer import LogWriter

    d = tmp_path / "robot"
    d.mkdir()
    with LogWriter(d / "robot.mcap", {"schema_version": "1.0", "source": "robot",
                                      "toolkit_version": "x"}):
        pass
    before = tree_digest(d)
    assert main(["golden", "refresh", str(d)]) == 3
    out = capsys.readouterr().out
    assert "robot.mcap" in out and "failed" in out and "doraemon agent-pass" in out
    assert tree_digest(d) == before
    assert main(["golden", "refresh", str(d), "--accept"]) == 3
    assert "not accepting" in capsys.readouterr().out and tree_digest(d) == before
    assert main(["golden", "refresh", str(d), "--staging", str(d / "inside")]) == 2
    assert "outside" in capsys.readouterr().err
    interrupted = tmp_path / "interrupted"  # a refresh killed half-way: ours, so reused
    interrupted.mkdir()
    (interrupted / "doraemon-golden-refresh.json").write_text(json.dumps(
        {"format": "doraemon-golden-refresh", "version": 1, "complete": False, "logs": []}))
    (interrupted / "robot.mcap").write_bytes(b"half a log")
    assert main(["golden", "refresh", str(d), "--staging", str(interrupted), "--accept"]) == 3
    out = capsys.readouterr().out
    assert "accepting the logs staged" not in out and "robot.mcap" in out
    assert not (interrupted / "robot.mcap").exists() and tree_digest(d) == before
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "mine.txt").write_text("a user's file")
    assert main(["golden", "refresh", str(d), "--staging", str(tmp_path / "foreign")]) == 3
    assert (tmp_path / "foreign" / "mine.txt").read_text() == "a user's file"


def test_before_after_table_shows_what_changed():
    from recorders.golden import Metrics, Outcome, before_after_table

    old = Metrics(12, True, 0.403, 0.676, 0.148)
    new = Metrics(14, False, 0.0, 0.7, 0.148)
    text = before_after_table([
        Outcome("a.mcap", "re-recorded", "x", old, new, 3, "step 3: chosen differs"),
        Outcome("b.mcap", "re-recorded", "y", old, old, None),
        Outcome("c.mcap", "replayed", "z", old, None, None, note="a robot log"),
    ])
    lines = text.splitlines()
    assert lines[1].split() == ["a.mcap", "re-recorded", "12", "->", "14", "yes", "->", "no",
                                "40.3", "->", "0.0", "67.6", "->", "70.0", "14.8", "(same)", "3"]
    assert lines[2].split()[-1] == "none" and "(same)" in lines[2]
    assert lines[3].split()[:3] == ["c.mcap", "replayed", "12"]
    assert "a.mcap: step 3: chosen differs" in text and "c.mcap: a robot log" in text
