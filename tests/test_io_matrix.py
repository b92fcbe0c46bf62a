"""One way in and one way out (issue 30): every output flag of every verb on a read-only
folder, on a full file system and pointed at an input (directly, by a hard link, by a
symbolic link) is exit 3 in one line with the input untouched; every reading verb refuses a
FIFO at once; and the data-loss findings 1-5, 10, 12, 17 and 19, one test each.

The read-only and full file systems are small tmpfs mounts (``chmod`` does not stop root);
they are skipped, with the reason, where this process cannot mount (not root, no
CAP_SYS_ADMIN in a container)."""

from __future__ import annotations

import contextlib
import errno
import hashlib
import os
import shutil
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from doraemon_replay.cli.main import main
from doraemon_replay.log.doctor import check

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = sorted((ROOT / "fixtures" / "golden").glob("*.mcap"))
LOG = GOLDEN[1]


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    assert "Traceback" not in err and "internal error" not in err, err
    return code, out, err


def _error_lines(err: str) -> list[str]:
    """Standard error without progress bars (tqdm draws with carriage returns)."""
    return [ln for ln in err.splitlines() if ln.strip() and "\r" not in ln and "%|" not in ln]


def _digest(path: Path) -> str:
    if path.is_dir():
        return "".join(_digest(p) for p in sorted(path.iterdir()))
    return hashlib.sha256(path.read_bytes()).hexdigest()


# -- mounts -----------------------------------------------------------------------------------
def _mount(target: Path, options: str) -> None:
    if os.geteuid() != 0:
        pytest.skip("a tmpfs mount needs root (chmod does not make a folder read-only for root)")
    target.mkdir(parents=True, exist_ok=True)
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(target)],
                         capture_output=True, text=True, timeout=30)
    if res.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {res.stderr.strip() or res.returncode}")


def _umount(target: Path) -> None:
    subprocess.run(["umount", "-l", str(target)], capture_output=True, timeout=30)


@pytest.fixture
def read_only_dir(tmp_path: Path) -> Iterator[Path]:
    """An empty folder on a read-only mount."""
    target = tmp_path / "ro"
    _mount(target, "size=1m,ro")
    try:
        yield target
    finally:
        _umount(target)


@pytest.fixture
def full_dir(tmp_path: Path) -> Iterator[Path]:
    """A folder on a file system with no free block left (files can be created, not filled)."""
    target = tmp_path / "full"
    _mount(target, "size=64k")
    try:
        fd = os.open(target / ".filler", os.O_WRONLY | os.O_CREAT, 0o644)
        with contextlib.suppress(OSError):
            while True:
                os.write(fd, b"\0" * 4096)
        os.close(fd)
        yield target
    finally:
        _umount(target)


# -- the inputs the cases read ----------------------------------------------------------------
@dataclass
class Inputs:
    log: Path
    other: Path  # a second log (view with several logs)
    cut: Path  # a truncated log (doctor --recover)
    cache: Path  # a VLM cache file (cache import)
    bag: Path  # a bare rosbag2 .db3 file (import-ros2)
    goldens: Path  # a folder of one golden (golden refresh)


@pytest.fixture
def inputs(tmp_path: Path) -> Inputs:
    d = tmp_path / "in"
    d.mkdir()
    log, other = d / "log.mcap", d / "other.mcap"
    shutil.copy(LOG, log)
    shutil.copy(GOLDEN[2], other)
    data = LOG.read_bytes()
    cut = d / "cut.mcap"
    cut.write_bytes(data[: len(data) * 3 // 4])
    cache = d / "answers.vlmcache.jsonl"
    assert main(["cache", "export", str(log), "--out", str(cache)]) == 0
    from tests.ros2_db3 import odometry_scene, write_db3

    bag = write_db3(d / "bag", odometry_scene(seconds=2.0)[0], bare=True)
    goldens = d / "goldens"
    goldens.mkdir()
    shutil.copy(LOG, goldens / LOG.name)
    return Inputs(log, other, cut, cache, bag, goldens)


# -- every output flag of every verb ----------------------------------------------------------
def _free_port() -> int:
    """A port pair (N, N+1) free now; the server is never started (the output fails first)."""
    import socket

    for _ in range(50):
        with socket.socket() as a:
            a.bind(("127.0.0.1", 0))
            port = a.getsockname()[1]
            with socket.socket() as b:
                try:
                    b.bind(("127.0.0.1", port + 1))
                except OSError:
                    continue
        return int(port)
    raise RuntimeError("no free port pair")


Build = Callable[[Inputs, Path], list[str]]
# name -> (the input it reads or None, argv for the output path OUT, whether OUT is a folder)
CASES: dict[str, tuple[str | None, Build]] = {
    "view --save": ("log", lambda i, o: ["view", str(i.log), "--save", str(o)]),
    "view --save, several logs": ("log", lambda i, o: ["view", str(i.log), str(i.other),
                                                       "--save", str(o)]),
    "view --web --save": ("log", lambda i, o: ["view", str(i.log), "--web", "--port",
                                               str(_free_port()), "--save", str(o)]),
    "eval --out": ("log", lambda i, o: ["eval", str(i.log), "--no-paper-aori", "--out", str(o)]),
    "eval --csv": ("log", lambda i, o: ["eval", str(i.log), "--no-paper-aori", "--csv", str(o)]),
    "eval --subgoals": ("log", lambda i, o: ["eval", str(i.log), "--no-paper-aori",
                                             "--subgoals", str(o)]),
    "eval --plots": ("log", lambda i, o: ["eval", str(i.log), "--no-paper-aori",
                                          "--plots", str(o)]),
    "doctor --recover": ("cut", lambda i, o: ["doctor", str(i.cut), "--recover", str(o)]),
    "cache export --out": ("log", lambda i, o: ["cache", "export", str(i.log), "--out", str(o)]),
    "cache import --out": ("cache", lambda i, o: ["cache", "import", str(i.cache),
                                                  "--out", str(o)]),
    "replay --report": ("log", lambda i, o: ["replay", str(i.log), "--report", str(o)]),
    "replay --junit": ("log", lambda i, o: ["replay", str(i.log), "--junit", str(o)]),
    "whatif --report": ("log", lambda i, o: ["whatif", str(i.log), "--set", "stuck.window=5",
                                             "--report", str(o)]),
    "sweep --out": ("log", lambda i, o: ["sweep", str(i.log), "--grid", "stuck.window=5",
                                         "--out", str(o)]),
    "agent-pass --out": ("log", lambda i, o: ["agent-pass", str(i.log), "--out", str(o)]),
    "import-ros2 --out": ("bag", lambda i, o: ["import-ros2", str(i.bag), "--out", str(o)]),
    "sim --out": (None, lambda i, o: ["sim", "--house-seed", "3", "--out", str(o)]),
    "record --out": (None, lambda i, o: ["record", "--house-seed", "3", "--max-steps", "1",
                                         "--set", "sim.width=160", "--set", "sim.height=90",
                                         "--out", str(o)]),
    "record --out, 2 workers": (None, lambda i, o: ["record", "--house-seed", "3", "--max-steps",
                                                    "1", "--episodes", "2", "--workers", "2",
                                                    "--set", "sim.width=160", "--set",
                                                    "sim.height=90", "--out", str(o)]),
    "sim --spec-out": (None, lambda i, o: ["sim", "--house-seed", "3", "--out",
                                           str(o.parent.parent / "house.png"), "--spec-out",
                                           str(o)]),
    "resim --out": ("log", lambda i, o: ["resim", str(i.log), "--out", str(o)]),
    "demo --out": (None, lambda i, o: ["demo", "--out", str(o), "--episodes", "1"]),
    "golden refresh --staging": ("log", lambda i, o: ["golden", "refresh", str(i.goldens),
                                                      "--staging", str(o)]),
}
FOLDER_OUTPUTS = {"eval --plots", "record --out", "record --out, 2 workers", "resim --out",
                  "demo --out", "golden refresh --staging"}
FILE_NAMES = {"view --save": "v.rrd", "view --save, several logs": "v.rrd",
              "view --web --save": "v.rrd", "eval --out": "t.parquet", "eval --csv": "t.csv",
              "eval --subgoals": "s.parquet", "doctor --recover": "r.mcap",
              "cache export --out": "c.jsonl", "cache import --out": "c.jsonl",
              "replay --report": "r.json", "replay --junit": "j.xml",
              "whatif --report": "w.json", "sweep --out": "s.parquet",
              "agent-pass --out": "a.mcap", "import-ros2 --out": "i.mcap",
              "sim --out": "house.png", "sim --spec-out": "spec.json"}


def _target(case: str, folder: Path) -> Path:
    return folder / ("out" if case in FOLDER_OUTPUTS else FILE_NAMES[case])


def _refused(capsys: pytest.CaptureFixture[str], argv: list[str], where: Path,
             inputs: Inputs) -> str:
    before = {name: _digest(getattr(inputs, name)) for name in
              ("log", "other", "cut", "cache", "bag", "goldens")}
    code, _, err = _run(capsys, *argv)
    lines = _error_lines(err)
    assert code == 3, (argv, err)
    assert str(where) in err, (argv, err)
    if argv[0] not in ("record", "demo"):  # these also say, per episode, which one failed
        assert len(lines) == 1, (argv, err)
    after = {name: _digest(getattr(inputs, name)) for name in before}
    assert after == before, argv
    return err


@pytest.mark.parametrize("case", sorted(CASES))
def test_every_output_on_a_read_only_folder_is_one_line_exit_3(case, inputs, read_only_dir,
                                                                 capsys):
    argv = CASES[case][1](inputs, _target(case, read_only_dir))
    err = _refused(capsys, argv, read_only_dir, inputs)
    assert "read-only" in err, err


@pytest.mark.parametrize("case", sorted(CASES))
def test_every_output_on_a_full_disk_is_one_line_exit_3(case, inputs, full_dir, capsys):
    out = _target(case, full_dir)
    argv = CASES[case][1](inputs, out)
    err = _refused(capsys, argv, full_dir, inputs)
    assert "disk is full" in err, err
    left = sorted(p.name for p in full_dir.rglob("*") if p.name != ".filler" and not p.is_dir()
                  # A log cut short stays as NAME.mcap.partial, for doctor --recover.
                  and not p.name.endswith(".mcap.partial"))
    assert left == [], left  # no half-written file, no staging file
    assert not out.is_file()


@pytest.mark.parametrize("link", ["same path", "hard link", "symbolic link"])
@pytest.mark.parametrize("case", sorted(c for c, (src, _) in CASES.items()
                                        if src is not None and c not in FOLDER_OUTPUTS
                                        # writes OUT_0, OUT_1: finding 2's test has those
                                        and c != "view --save, several logs"))
def test_no_output_is_an_input_through_any_link(case, link, inputs, tmp_path, capsys):
    source = getattr(inputs, CASES[case][0] or "log")
    if link == "same path":
        out = source
    else:
        out = tmp_path / ("hard" if link == "hard link" else "sym") / source.name
        out.parent.mkdir()
        (os.link if link == "hard link" else os.symlink)(source, out)
    err = _refused(capsys, [*CASES[case][1](inputs, out), "--force"], out, inputs)
    assert "input" in err, err


# -- a FIFO given to each reading verb --------------------------------------------------------
@contextlib.contextmanager
def _unblocking(fifo: Path, after: float) -> Iterator[None]:
    """Should a reader block on ``fifo``, open its other end after ``after`` seconds, so that
    the test fails on time instead of hanging."""
    stop = threading.Event()

    def release() -> None:
        if stop.wait(after):
            return
        while not stop.is_set():
            try:
                fd = os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)
            except OSError as exc:  # ENXIO: no reader yet
                if exc.errno not in (errno.ENXIO, errno.ENOENT):
                    return
                time.sleep(0.05)
                continue
            os.close(fd)

    thread = threading.Thread(target=release, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(5)


READERS: dict[str, Callable[[Path, Path], list[str]]] = {
    "replay": lambda f, o: ["replay", str(f)],
    "doctor": lambda f, o: ["doctor", str(f)],
    "doctor --recover": lambda f, o: ["doctor", str(f), "--recover", str(o / "r.mcap")],
    "eval": lambda f, o: ["eval", str(f), "--no-paper-aori"],
    "view --save": lambda f, o: ["view", str(f), "--save", str(o / "v.rrd")],
    "whatif": lambda f, o: ["whatif", str(f), "--set", "stuck.window=5"],
    "sweep": lambda f, o: ["sweep", str(f), "--grid", "stuck.window=5", "--out",
                           str(o / "s.parquet")],
    "agent-pass": lambda f, o: ["agent-pass", str(f), "--out", str(o / "a.mcap")],
    "cache export": lambda f, o: ["cache", "export", str(f), "--out", str(o / "c.jsonl")],
    "cache import": lambda f, o: ["cache", "import", str(f), "--out", str(o / "c.jsonl")],
    "import-ros2": lambda f, o: ["import-ros2", str(f), "--out", str(o / "i.mcap")],
}


@pytest.mark.parametrize("verb", sorted(READERS))
def test_a_fifo_is_refused_at_once_by_every_reading_verb(verb, tmp_path, capsys):
    fifo = tmp_path / "L.mcap"
    os.mkfifo(fifo)
    start = time.monotonic()
    with _unblocking(fifo, after=5.0):
        code, _, err = _run(capsys, *READERS[verb](fifo, tmp_path))
    assert time.monotonic() - start < 5.0, f"{verb} waited on the FIFO"
    assert code == 3, err
    assert "pipe" in err and str(fifo) in err, err
    assert list(tmp_path.glob("*.partial")) == []


def test_a_fifo_inside_a_bag_folder_is_refused_at_once(tmp_path, capsys):
    from tests.ros2_db3 import odometry_scene, write_db3

    bag = write_db3(tmp_path / "bag", odometry_scene(seconds=2.0)[0])
    split = bag / f"{bag.name}.db3"
    split.unlink()
    os.mkfifo(split)
    start = time.monotonic()
    with _unblocking(split, after=5.0):
        code, _, err = _run(capsys, "import-ros2", str(bag), "--out", str(tmp_path / "i.mcap"))
    assert time.monotonic() - start < 5.0
    assert code == 3 and "pipe" in err and str(split) in err, err


def test_a_log_through_a_pipe_is_called_a_pipe_not_damaged(tmp_path):
    """``replay <(cat LOG)``: the log is fine; what is wrong is that it comes through a pipe."""
    res = subprocess.run(["bash", "-c", f'exec "$0" -m doraemon_replay.cli.main replay '
                          f'<(cat "{LOG}")', os.environ.get("PYTHON", _python())],
                         capture_output=True, text=True, timeout=120, cwd=ROOT,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert res.returncode == 3, res.stderr
    assert "pipe" in res.stderr and "copy it to a file" in res.stderr, res.stderr
    assert "damaged" not in res.stderr and "--recover" not in res.stderr, res.stderr


def _python() -> str:
    import sys

    return sys.executable


def test_devices_and_folders_are_refused_as_inputs(tmp_path, capsys):
    for argv in (["replay", "/dev/null"], ["doctor", "/dev/zero"], ["replay", str(tmp_path)],
                 ["cache", "import", str(tmp_path), "--out", str(tmp_path / "c.jsonl")]):
        code, _, err = _run(capsys, *argv)
        assert code == 3 and argv[-1 if argv[0] != "cache" else 2] in err, (argv, err)


# -- the findings, one test each --------------------------------------------------------------
@pytest.mark.parametrize("link", ["same path", "hard link"])
def test_finding_1_replay_junit_never_writes_over_the_log(link, tmp_path, capsys):
    log = tmp_path / "L.mcap"
    shutil.copy(LOG, log)
    out = log if link == "same path" else tmp_path / "hard.xml"
    if link == "hard link":
        os.link(log, out)
    before = log.read_bytes()
    code, _, err = _run(capsys, "replay", str(log), "--junit", str(out))
    assert code == 3 and "input" in err
    assert log.read_bytes() == before and check(log).status == "healthy"


def test_finding_1_junit_is_staged_and_needs_force_to_replace(tmp_path, capsys):
    junit = tmp_path / "reports" / "junit.xml"
    assert _run(capsys, "replay", str(LOG), "--junit", str(junit))[0] == 0
    first = junit.read_bytes()
    junit.write_bytes(b"mine")
    code, _, err = _run(capsys, "replay", str(LOG), "--junit", str(junit))
    assert code == 3 and "--force" in err and junit.read_bytes() == b"mine"
    assert _run(capsys, "replay", str(LOG), "--junit", str(junit), "--force")[0] == 0
    assert junit.read_bytes().startswith(first[:38])
    assert list(junit.parent.glob("*.partial")) == []


def test_finding_2_view_checks_every_derived_name(tmp_path, capsys):
    d = tmp_path / "o5"
    d.mkdir()
    shutil.copy(LOG, d / "L_0.mcap")
    shutil.copy(GOLDEN[2], d / "M.mcap")
    before = (d / "L_0.mcap").read_bytes()
    code, _, err = _run(capsys, "view", str(d / "L_0.mcap"), str(d / "M.mcap"),
                        "--save", str(d / "L.mcap"))
    assert code == 3 and "L_0.mcap is also an input" in err
    assert (d / "L_0.mcap").read_bytes() == before and not (d / "L_1.mcap").exists()
    # Existing ep_0.rrd / ep_1.rrd are kept without --force.
    (d / "ep_1.rrd").write_bytes(b"mine")
    code, _, err = _run(capsys, "view", str(d / "L_0.mcap"), str(d / "M.mcap"),
                        "--save", str(d / "ep.rrd"))
    assert code == 3 and "ep_1.rrd exists" in err and "--force" in err
    assert (d / "ep_1.rrd").read_bytes() == b"mine" and not (d / "ep_0.rrd").exists()


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_finding_3_import_ros2_never_writes_over_a_split_of_its_bag_folder(storage, tmp_path,
                                                                          capsys):
    from tests.ros2_db3 import odometry_scene

    events = odometry_scene(seconds=2.0)[0]
    if storage == "sqlite3":
        from tests.ros2_db3 import write_db3

        bag = write_db3(tmp_path / "bag", events)
    else:
        from tests.ros2_bags import write_mcap

        bag = tmp_path / "bag"
        bag.mkdir()
        write_mcap(bag / "bag_0.mcap", events)
    [split] = [p for p in bag.iterdir() if p.suffix in (".db3", ".mcap")]
    before = _digest(bag)
    code, _, err = _run(capsys, "import-ros2", str(bag), "--out", str(split), "--force")
    assert code == 3 and "input" in err, err
    assert _digest(bag) == before


def test_finding_4_doctor_recovers_a_partial_into_its_final_name(tmp_path, capsys):
    data = LOG.read_bytes()
    partial = tmp_path / "X.mcap.partial"
    partial.write_bytes(data[: len(data) * 3 // 4])
    before = partial.read_bytes()
    code, out, err = _run(capsys, "doctor", str(partial), "--recover", str(tmp_path / "X.mcap"))
    assert code in (0, 1), err
    assert "recovered" in out
    assert partial.read_bytes() == before  # the input is never touched
    assert check(tmp_path / "X.mcap").status == "healthy"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["X.mcap", "X.mcap.partial"]


def test_finding_4_an_interrupted_recover_leaves_the_input(tmp_path, monkeypatch):
    import doraemon_replay.log.doctor as doctor

    data = LOG.read_bytes()
    partial = tmp_path / "X.mcap.partial"
    partial.write_bytes(data[: len(data) * 3 // 4])
    before = partial.read_bytes()

    def interrupted(*a, **k):  # Ctrl-C in the middle of the write
        raise KeyboardInterrupt

    monkeypatch.setattr(doctor.Writer, "finish", interrupted)
    with pytest.raises(KeyboardInterrupt):
        doctor.recover(partial, tmp_path / "X.mcap")
    assert partial.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["X.mcap.partial"]


def test_finding_5_view_on_a_full_disk_leaves_no_file(full_dir, capsys):
    code, _, err = _run(capsys, "view", str(LOG), "--save", str(full_dir / "v.rrd"))
    assert code == 3 and "disk is full" in err and len(_error_lines(err)) == 1, err
    assert sorted(p.name for p in full_dir.iterdir()) == [".filler"]


def test_finding_10_a_failed_cleanup_does_not_hide_the_error(tmp_path, monkeypatch):
    """The root cause of exit 70 on a read-only file system: removing the staging file raised."""
    from doraemon_replay.errors import InputError
    from doraemon_replay.files.outputs import atomic_output

    real_unlink = Path.unlink

    def read_only(self, missing_ok=False):
        if self.name.endswith(".partial"):
            raise OSError(errno.EROFS, "Read-only file system")
        return real_unlink(self, missing_ok=missing_ok)

    monkeypatch.setattr(Path, "unlink", read_only)
    out = tmp_path / "x.json"
    with pytest.raises(InputError, match=r"x\.json: No space left on device"):
        with atomic_output(out) as part:
            part.write_bytes(b"{")
            raise OSError(errno.ENOSPC, "No space left on device")
    assert not out.exists()


def test_finding_10_record_on_a_full_disk_is_exit_3(full_dir, capsys):
    code, _, err = _run(capsys, "record", "--house-seed", "3", "--max-steps", "1", "--set",
                        "sim.width=160", "--set", "sim.height=90", "--out", str(full_dir / "l"))
    assert code == 3 and "disk is full" in err, err


def test_finding_10_the_log_writer_closing_on_a_full_disk_says_so(tmp_path, monkeypatch):
    """``close()`` flushes what the file object buffered: ENOSPC may first show there."""
    import io

    from doraemon_replay.errors import InputError
    from doraemon_replay.log.writer import LogWriter

    w = LogWriter(tmp_path / "x.mcap", {"schema_version": "1.0"})
    real_close = w._fh.close

    def full() -> None:
        real_close()
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(w, "_fh", io.BufferedWriter(io.FileIO(w.partial, "ab")))
    monkeypatch.setattr(w._fh, "close", full)
    w.log(0, "hello")
    w.end_step()
    with pytest.raises(InputError, match="disk is full"):
        w.close()
    assert not (tmp_path / "x.mcap").exists()


@pytest.mark.parametrize("where", ["folder", "/dev/full", "read-only", "parent is a file"])
def test_finding_17_junit_errors_are_exit_3(where, tmp_path, capsys, request):
    if where == "folder":
        target = tmp_path / "reports"
        target.mkdir()
    elif where == "/dev/full":
        target = Path("/dev/full")
    elif where == "read-only":
        target = request.getfixturevalue("read_only_dir") / "junit.xml"
    else:
        (tmp_path / "file").write_text("x")
        target = tmp_path / "file" / "junit.xml"
    code, _, err = _run(capsys, "replay", str(LOG), "--junit", str(target), "--force")
    assert code == 3 and str(target) in err and len(_error_lines(err)) == 1, err


def test_finding_19_logs_with_one_base_name_get_figures_of_their_own(tmp_path, capsys):
    a, b = tmp_path / "a" / "same.mcap", tmp_path / "b" / "same.mcap"
    for p, src in ((a, LOG), (b, GOLDEN[2])):
        p.parent.mkdir()
        shutil.copy(src, p)
    plots = tmp_path / "plots"
    code, _, err = _run(capsys, "eval", str(a), str(b), "--no-paper-aori", "--plots", str(plots))
    assert code == 0, err
    assert sorted(p.name for p in plots.iterdir()) == [
        "groups.png", "series_a_same.png", "series_b_same.png", "trajectory_a_same.png",
        "trajectory_b_same.png"]


def test_figure_names_are_distinct_and_short():
    from evaluators.plots import figure_names

    assert figure_names(["x/a.mcap", "x/b.mcap"]) == ["a", "b"]
    assert figure_names(["r/a/s.mcap", "r/b/s.mcap", "t.mcap"]) == ["a_s", "b_s", "t"]
    twice = figure_names(["a/s.mcap", "a/s.mcap"])  # one log by two spellings (a link)
    assert len(set(twice)) == 2 and twice[0] != "s"


def test_golden_accept_into_a_read_only_folder_is_exit_3_and_moves_nothing(tmp_path, capsys):
    goldens = tmp_path / "goldens"
    _mount(goldens, "size=4m")
    try:
        shutil.copy(LOG, goldens / LOG.name)
        staging = tmp_path / "staging"
        assert _run(capsys, "golden", "refresh", str(goldens), "--staging", str(staging))[0] \
            in (0, 1)
        res = subprocess.run(["mount", "-o", "remount,ro", str(goldens)], capture_output=True,
                             text=True, timeout=30)
        if res.returncode != 0:
            pytest.skip(f"cannot remount read-only: {res.stderr.strip()}")
        before = _digest(goldens)
        code, _, err = _run(capsys, "golden", "refresh", str(goldens), "--staging",
                            str(staging), "--accept")
        assert code == 3 and "read-only" in err and str(goldens) in err, err
        assert len([ln for ln in _error_lines(err) if "error" in ln]) == 1, err
        assert _digest(goldens) == before and (staging / LOG.name).is_file()
    finally:
        _umount(goldens)
