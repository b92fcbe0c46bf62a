"""Output files of every verb: checked paths, atomic writes and claims for concurrent runs.

Every file the toolkit writes goes through here, so every verb behaves the same:

- :func:`check_output` refuses to write over an input or (without ``--force``)
  an existing file, refuses what is not a regular file (``/dev/full``), and
  creates missing parent folders; any failure is an :class:`InputError`
  (exit 3) naming the path and what to do.
- :func:`atomic_output` hands out ``NAME.partial`` in the same folder and
  renames it to ``NAME`` only when the write finished, so a failed or killed
  run never leaves a half-written file under the final name (``*.mcap`` never
  matches an unfinished log; ``doraemon doctor --recover`` reads one).
- :func:`claim` takes an episode for one run by an exclusive create of
  ``NAME.claim``; a claim whose process is gone is taken over, so it never
  blocks a re-run.
"""

from __future__ import annotations

import errno
import json
import os
import socket
import stat
from collections.abc import Iterable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path

from doraemon_replay.errors import InputError

PARTIAL_SUFFIX = ".partial"
CLAIM_SUFFIX = ".claim"

_HINTS = {
    errno.ENOSPC: "the disk is full: free some space or choose another location",
    errno.EDQUOT: "the disk quota is exceeded: free some space or choose another location",
    errno.EACCES: "permission denied: choose a location you can write to",
    errno.EPERM: "not permitted: choose a location you can write to",
    errno.EROFS: "read-only file system: choose another location",
    errno.ENOENT: "the folder cannot be created there: choose another location",
    errno.ENOTDIR: "a part of the path is a file, not a folder: choose another location",
    errno.EISDIR: "it is a folder: name a file",
}


class OutputExists(InputError):
    """An output file exists and ``--force`` was not given."""


def partial_path(path: str | Path) -> Path:
    """Where ``path`` is written until it is finished: ``NAME.partial`` beside it."""
    p = Path(path)
    return p.with_name(p.name + PARTIAL_SUFFIX)


def output_error(path: str | Path, exc: OSError) -> InputError:
    """One line for an OS error while writing ``path`` (full disk, permissions, ...)."""
    hint = _HINTS.get(exc.errno or 0, "choose another location")
    reason = exc.strerror or type(exc).__name__
    if hint.lower().startswith(reason.lower()):  # the hint already says it: say it once
        return InputError(f"cannot write {path}: {hint}")
    return InputError(f"cannot write {path}: {reason}; {hint}")


def _identity(path: Path) -> tuple[int, int] | None:
    """The (device, inode) of what ``path`` names, through symbolic links; None if nothing."""
    try:
        st = os.stat(path)
    except (OSError, ValueError):
        return None
    return st.st_dev, st.st_ino


def input_identities(inputs: Iterable[str | Path]) -> dict[tuple[int, int], Path]:
    """The files the ``inputs`` are, by (device, inode): a hard or symbolic link to one is that
    file. A folder input (a ROS 2 bag) brings every file under it (its split files)."""
    ids: dict[tuple[int, int], Path] = {}
    for src in inputs:
        src = Path(src)
        ident = _identity(src)
        if ident is None:
            continue
        ids[ident] = src
        if src.is_dir():
            for folder, _, files in os.walk(src):
                for name in files:
                    f = Path(folder) / name
                    ident = _identity(f)
                    if ident is not None:
                        ids.setdefault(ident, f)
    return ids


def _input_named(path: Path, ids: dict[tuple[int, int], Path]) -> Path | None:
    ident = _identity(path)
    return ids.get(ident) if ident is not None else None


def check_output(path: str | Path, *, force: bool = False, inputs: Iterable[str | Path] = (),
                 flag: str = "--out", atomic: bool = False) -> Path:
    """Check that ``path`` may be written, create its missing parent folders, and return it.

    ``atomic``: the caller writes through :func:`atomic_output`, which stages under a name that
    is no input; otherwise the caller stages at ``NAME.partial`` and that must be no input.
    """
    out = Path(path)
    ids = input_identities(inputs)
    src = _input_named(out, ids)
    if src is not None:
        same = "" if src == out else f" (the same file as {src})"
        raise InputError(f"{flag} {out} is also an input{same}; name a new file (an input is "
                         "never overwritten)")
    if not atomic:
        src = _input_named(partial_path(out), ids)
        if src is not None:
            raise InputError(f"{flag} {out}: it would be written as {partial_path(out)}, which "
                             "is an input; name another output")
    try:
        st = out.stat()
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise output_error(out, exc) from None
    if st is not None:
        if stat.S_ISDIR(st.st_mode):
            raise InputError(f"{flag} {out} is a folder; name a file")
        if not stat.S_ISREG(st.st_mode):
            raise InputError(f"{flag} {out} is not a regular file (a device or a pipe); name a "
                             "file in a folder you can write to")
        if not force:
            raise OutputExists(f"{out} exists; pass --force to overwrite it")
    make_folder(out.parent, purpose=f"cannot write {out}: ")
    _check_writable(out)
    return out


def _check_writable(out: Path) -> None:
    """Refuse at once a folder the file cannot be created in (a read-only mount, no write
    permission), rather than after the work that was to fill it. ``access`` answers for the
    real user, and for root on a read-only mount too; a full disk shows only when written."""
    folder = out.parent
    try:
        read_only = bool(os.statvfs(folder).f_flag & os.ST_RDONLY)
    except OSError as exc:
        raise output_error(out, exc) from None
    if read_only:
        raise output_error(out, OSError(errno.EROFS, os.strerror(errno.EROFS)))
    if not os.access(folder, os.W_OK | os.X_OK):
        raise output_error(out, OSError(errno.EACCES, os.strerror(errno.EACCES)))


def check_outputs(paths: Iterable[str | Path], *, force: bool = False,
                  inputs: Iterable[str | Path] = (), flag: str = "--out",
                  atomic: bool = False) -> list[Path]:
    """:func:`check_output` for each of several outputs of one run (derived names included),
    which must also be distinct from each other."""
    outs: list[Path] = []
    for p in paths:
        out = check_output(p, force=force, inputs=inputs, flag=flag, atomic=atomic)
        if any(os.path.abspath(out) == os.path.abspath(o) for o in outs):
            raise InputError(f"{flag}: {out} would be written twice in one run; name the "
                             "outputs apart")
        outs.append(out)
    return outs


def make_folder(folder: str | Path, *, purpose: str = "") -> Path:
    """Create ``folder`` and its parents; a failure is an :class:`InputError` (its message
    starts with ``purpose``)."""
    d = Path(folder)
    if d.is_dir():
        return d
    if d.exists():
        raise InputError(f"{purpose}{d} exists and is not a folder; choose another location")
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{purpose}cannot create the folder {d}: {exc.strerror or exc}; "
                         f"{_HINTS.get(exc.errno or 0, 'choose another location')}") from None
    return d


def publish(partial: Path, final: Path) -> None:
    """Rename a finished ``partial`` to ``final`` (atomic on one file system)."""
    try:
        os.replace(partial, final)
    except OSError as exc:
        raise output_error(final, exc) from None


def _create_staging(final: Path) -> Path:
    """Create and return a new, empty staging file beside ``final``: ``NAME.partial``, or
    ``NAME.N.partial`` when that name is taken (an input, or an earlier run's leftover, which
    is never written over)."""
    for n in range(100):
        part = partial_path(final) if n == 0 else final.with_name(f"{final.name}.{n}"
                                                                    f"{PARTIAL_SUFFIX}")
        try:
            fd = os.open(part, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o644)
        except FileExistsError:
            continue
        except OSError as exc:
            raise output_error(final, exc) from None
        os.close(fd)
        return part
    raise InputError(f"cannot write {final}: {final.name}.*.partial are all taken by earlier "
                     "runs; remove them")


def _discard(part: Path) -> None:
    """Remove a staging file; a failure here (a read-only or vanished folder) must not hide
    the error that got us here."""
    with suppress(OSError):
        part.unlink(missing_ok=True)


@contextmanager
def atomic_output(path: str | Path, *, force: bool = False, inputs: Iterable[str | Path] = (),
                  flag: str = "--out") -> Iterator[Path]:
    """Yield a new staging path to write (``NAME.partial``); on success it becomes ``path``.

    The staging file is created here, exclusively, so it is never an input or another
    run's file. On any failure it is removed (a half-written table or figure is worth
    nothing) and an OS error, the cleanup's included, becomes one :class:`InputError` line.
    """
    final = check_output(path, force=force, inputs=inputs, flag=flag, atomic=True)
    part = _create_staging(final)
    try:
        yield part
        if not part.exists():  # pragma: no cover - a writer that ignored the path it was given
            raise InputError(f"{final}: nothing was written")
        publish(part, final)
    except OSError as exc:
        _discard(part)
        raise output_error(final, exc) from None
    except BaseException:
        _discard(part)
        raise


def write_bytes(path: str | Path, data: bytes, *, force: bool = False,
                inputs: Iterable[str | Path] = (), flag: str = "--out") -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_output`)."""
    with atomic_output(path, force=force, inputs=inputs, flag=flag) as part:
        with part.open("wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    return Path(path)


# -- claims ---------------------------------------------------------------------------------
def _start_time(pid: int) -> str | None:
    """The kernel's start time of ``pid`` (tells a reused pid apart), or None."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            text = fh.read().decode("ascii", "replace")
    except OSError:
        return None
    return text.rsplit(")", 1)[-1].split()[19]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _owner() -> dict[str, object]:
    pid = os.getpid()
    return {"pid": pid, "host": socket.gethostname(), "start": _start_time(pid)}


@dataclass
class Claim:
    """This process's claim on ``target``; :meth:`release` it when the work is done."""

    target: Path
    file: Path

    def release(self) -> None:
        with suppress(FileNotFoundError):
            self.file.unlink()


@dataclass(frozen=True)
class Holder:
    """Who holds a claim (as written in its claim file)."""

    pid: int | None
    host: str | None
    live: bool

    def describe(self) -> str:
        return f"pid {self.pid} on {self.host}" if self.pid is not None else "another run"


def claim_holder(file: Path) -> Holder | None:
    """The holder of the claim ``file``; ``live`` False when its process is gone."""
    try:
        data = json.loads(file.read_text())
        pid, host, start = int(data["pid"]), str(data["host"]), data.get("start")
    except FileNotFoundError:
        return None
    except (OSError, ValueError, KeyError, TypeError):
        return Holder(None, None, False)  # unreadable: a claim cut short by a crash
    if host != socket.gethostname():
        return Holder(pid, host, True)  # another machine's process cannot be checked from here
    live = _alive(pid) and (start is None or _start_time(pid) in (None, start))
    return Holder(pid, host, live)


def claim(target: str | Path) -> Claim | Holder:
    """Claim ``target`` for this process by creating ``target.claim`` exclusively.

    Returns the :class:`Claim`, or the live :class:`Holder` of someone else's
    claim. A claim left by a process that is gone is removed and retaken.
    """
    target = Path(target)
    file = target.with_name(target.name + CLAIM_SUFFIX)
    body = json.dumps(_owner(), sort_keys=True).encode()
    for _ in range(8):
        try:
            fd = os.open(file, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            try:
                seen = file.read_bytes()
            except FileNotFoundError:
                continue  # released meanwhile: try again
            holder = claim_holder(file)
            if holder is None:
                continue
            if holder.live:
                return holder
            _take_over(file, seen)
            continue
        except OSError as exc:
            raise output_error(file, exc) from None
        try:
            os.write(fd, body)
        except OSError as exc:  # a full disk: no claim, and no empty claim file left
            os.close(fd)
            _discard(file)
            raise output_error(file, exc) from None
        os.close(fd)
        return Claim(target, file)
    holder = claim_holder(file)
    return holder if holder is not None else Holder(None, None, True)


def _take_over(file: Path, seen: bytes) -> None:
    """Remove the stale claim ``file`` (whose bytes were ``seen``), and only that one."""
    stale = file.with_name(f"{file.name}.stale-{os.getpid()}")
    try:
        os.rename(file, stale)  # only one of two racing re-runs gets the stale file
    except FileNotFoundError:
        return
    try:
        if stale.read_bytes() != seen:
            # Another re-run took over first and this rename moved its fresh claim: put it back.
            with suppress(FileExistsError):
                os.link(stale, file)
    finally:
        stale.unlink(missing_ok=True)
