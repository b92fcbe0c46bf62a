"""``import doraemon_replay as dr``: the notebook API gives what the CLI verbs give, loads
nothing heavy on import, and the example notebook runs on it."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

import doraemon_replay as dr
from doraemon_replay.cli.main import main
from doraemon_replay.errors import InputError, UsageError

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = sorted((ROOT / "fixtures" / "golden").glob("*.mcap"))


def test_import_is_cheap_and_names_load_on_first_use() -> None:
    code = ("import sys, doraemon_replay as dr; heavy = [m for m in ('numpy', 'pandas', 'torch', "
            "'mujoco', 'rerun', 'doraemon_replay.api') if m in sys.modules]; print(heavy); "
            "dr.evaluate; print('doraemon_replay.api' in sys.modules, 'torch' in sys.modules, "
            "'mujoco' in sys.modules)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                         cwd=ROOT, check=True)
    assert res.stdout.split("\n")[:2] == ["[]", "True False False"]
    assert {"evaluate", "replay_log", "open_log", "view"} <= set(dir(dr))
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        dr.nope  # noqa: B018
    # A submodule, once imported, would shadow a lazy name of the same spelling.
    import pkgutil

    submodules = {m.name for m in pkgutil.iter_modules(dr.__path__)}
    assert not submodules & set(dr.__all__)


def _plain(value: object) -> object:
    """A cell as ``eval --json`` writes it: NaN as null."""
    value = json.loads(json.dumps(value, default=str))
    return None if isinstance(value, float) and math.isnan(value) else value


def test_evaluate_gives_the_rows_of_eval(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["eval", *map(str, GOLDEN), "--json"]) == 0
    cli = json.loads(capsys.readouterr().out)
    rows = dr.evaluate(str(ROOT / "fixtures" / "golden" / "*.mcap"))
    assert list(rows.columns) == list(cli[0])
    for want, got in zip(cli, rows.to_dict(orient="records"), strict=True):
        diff = [k for k in want if _plain(got[k]) != want[k]]
        assert not diff, diff


def test_summarise_groups_with_intervals_as_eval_prints_them(capsys: pytest.CaptureFixture[str]
                                                             ) -> None:
    rows = dr.evaluate(GOLDEN)
    summary = dr.summarise(rows, by=["vlm_backend"])
    assert list(summary["vlm_backend"]) == ["standin:noisy", "standin:perfect"]
    assert list(summary["episodes"]) == [1, len(GOLDEN) - 1]  # one golden is the noisy one
    assert summary["SR 95% CI"].str.match(r"^\[\d+, \d+\]$").all()
    diffs = dr.differences(rows, by=["vlm_backend"])
    assert diffs and {d["metric"] for d in diffs} >= {"SR (%)", "SPL (%)"}
    assert main(["eval", *map(str, GOLDEN), "--by", "vlm_backend"]) == 0
    printed = capsys.readouterr().out
    sr = summary.set_index("vlm_backend").loc["standin:perfect", "SR (%)"]
    assert f"{sr:.1f}" in printed


def test_evaluate_raises_or_skips_an_unreadable_log(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file")
    with pytest.raises(InputError, match=r"bad\.mcap"):
        dr.evaluate([GOLDEN[0], bad])
    with pytest.warns(UserWarning, match=r"skipped .*bad\.mcap"):
        rows = dr.evaluate([GOLDEN[0], bad], strict=False)
    assert len(rows) == 1
    with pytest.raises(InputError, match="no file matches"):
        dr.evaluate(str(tmp_path / "none" / "*.mcap"))


def test_replay_gives_the_report_of_replay(tmp_path: Path) -> None:
    report = dr.replay_log(GOLDEN[0])
    assert report.ok and report.steps == report.matched > 0
    assert main(["replay", str(GOLDEN[0]), "--report", str(tmp_path / "r.json")]) == 0
    (cli,) = json.loads((tmp_path / "r.json").read_text())
    assert cli.pop("classname") == report.classname and cli.pop("text") == ""
    assert cli == json.loads(json.dumps(report.to_dict(), sort_keys=True, default=str))
    with pytest.raises(UsageError):
        dr.replay_log(GOLDEN[0], tolerance=-1)


def test_open_log_gives_typed_records_and_numpy_frames() -> None:
    with dr.open_log(GOLDEN[0]) as log:
        steps = list(log.records(dr.StepRecord))
        _, obs = next(iter(log.frames()))
    assert steps and all(isinstance(s, dr.StepRecord) for s in steps)
    assert obs.rgb.dtype.name == "uint8" and obs.rgb.ndim == 3 and obs.depth.dtype.name == "float32"
    names = [log.path.name for log in dr.open_logs(GOLDEN)]
    assert names == [p.name for p in GOLDEN]


def test_view_saves_the_recording_the_cli_saves(tmp_path: Path) -> None:
    pytest.importorskip("rerun")
    out = dr.view(GOLDEN[0], save=tmp_path / "a.rrd")
    assert out == [tmp_path / "a.rrd"] and out[0].stat().st_size > 10_000
    if not dr.notebook_viewer_available():
        with pytest.raises(UsageError, match="rerun-notebook"):
            dr.view(GOLDEN[0])


def test_the_example_notebook_runs_on_the_public_api() -> None:
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    path = ROOT / "examples" / "analysis.ipynb"
    nb = nbformat.read(path, as_version=4)
    code = "\n".join(c.source for c in nb.cells if c.cell_type == "code")
    assert "doraemon_replay as dr" in code
    imports = {line.split()[1] for line in code.splitlines() if line.startswith(("import ", "from "))}
    assert imports <= {"doraemon_replay", "pandas"}, imports  # the public API only
    assert not any(c.get("outputs") for c in nb.cells if c.cell_type == "code"), "outputs cleared"
    nbclient.NotebookClient(nb, timeout=180, kernel_name="python3",
                            resources={"metadata": {"path": str(ROOT)}}).execute()
    text = "\n".join(str(o.get("text", "")) + str(o.get("data", {}).get("text/plain", ""))
                     for c in nb.cells if c.cell_type == "code" for o in c.outputs)
    assert "standin:perfect" in text and "SR 95% CI" in text
    assert "of 6 steps match" in text
