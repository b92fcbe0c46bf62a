"""The Ray executor behind the seam of :mod:`doraemon_replay.runtime.executor` (``--executor ray``).

One Ray task per item (an episode, a log, a log x setting); results come back
as ``(index, result)`` in completion order, exactly like the local process
pool, so every verb writes the same files and tables whichever executor ran
it. ``workers`` caps the tasks in flight (default: the cluster's CPUs).

Files travel in one of two ways (:data:`FILE_MODES`):

- ``shared``: the workers see the driver's paths (one machine, NFS, a
  Kubernetes volume): tasks read logs and write into ``--out`` directly, with
  the atomic ``.partial`` rule and the episode claims of the local executor.
- ``driver``: the driver ships each input log's bytes to the task, and the
  task sends the files it wrote back; the driver writes them (atomically).
- ``auto`` (the default) decides per task: a task that sees the driver's
  input files (same size and modification time) and a probe file the driver
  put into the output folder uses the paths; otherwise the bytes travel.

A worker that dies mid-task is retried by Ray (:data:`TASK_RETRIES`); the
retry takes over the dead worker's claim and records the episode again from
scratch. Ctrl-C cancels the outstanding tasks (a running episode gets a
KeyboardInterrupt and is finished as interrupted, as with the local
executor), waits briefly for them and re-raises.

Ray is the ``[ray]`` extra: nothing here imports it until a run starts.
"""

from __future__ import annotations

import dataclasses
import os
import secrets
import shutil
import socket
import tempfile
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, TypeVar

from doraemon_replay.errors import ServiceError, UsageError
from doraemon_replay.files.inputs import check_input, open_input
from doraemon_replay.files.outputs import (
    CLAIM_SUFFIX,
    PARTIAL_SUFFIX,
    make_folder,
    output_error,
    write_bytes,
)
from doraemon_replay.runtime.pacing import announce_ray_pace, restore_env, start_ray_pace

T = TypeVar("T")
R = TypeVar("R")

FileMode = Literal["auto", "shared", "driver"]
FILE_MODES: tuple[str, ...] = ("auto", "shared", "driver")
INSTALL_LINE = "pip install 'doraemon-replay[ray]'"
TASK_RETRIES = 3
CANCEL_GRACE_S = 30.0
PROBE_PREFIX = ".doraemon-ray-probe-"

# Environment the workers need; API keys are deliberately absent (see README: the nodes
# get them from their own environment, so no key is written into Ray's job records).
WORKER_ENV = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE",
              "HF_HOME", "PYTHONPATH", "DORAEMON_VLM_PACE")
LOOPBACK_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_USAGE_STATS_ENABLED": "0"}


@dataclass(frozen=True)
class Files:
    """The files one item reads and the folder it writes into (for ``driver`` mode)."""

    reads: tuple[str, ...] = ()
    writes: str | None = None
    force: bool = False


def import_ray() -> Any:
    """``ray``, or a usage error with the install line when the extra is missing."""
    try:
        import ray
    except ImportError:
        raise UsageError(f"--executor ray needs Ray, which is not installed; install it with "
                         f"{INSTALL_LINE}") from None
    return ray


def _local_cluster_token() -> None:
    """Ray 2.61 turns token authentication on by default. A local cluster that this process
    starts gets a token of its own for its lifetime (in ``RAY_AUTH_TOKEN``, which every node
    it starts inherits), unless the user already configured one: nothing is written to
    ``~/.ray``, and no token reaches a log or a message."""
    configured = (os.environ.get("RAY_AUTH_TOKEN") or os.environ.get("RAY_AUTH_TOKEN_PATH")
                  or (Path.home() / ".ray" / "auth_token").is_file())
    if not configured:
        os.environ["RAY_AUTH_TOKEN"] = secrets.token_hex(32)


def worker_env() -> dict[str, str]:
    """The driver's values of :data:`WORKER_ENV` that are set, for the job's runtime env."""
    return {k: os.environ[k] for k in WORKER_ENV if os.environ.get(k)}


@dataclass
class RayExecutor:
    """Runs items as Ray tasks on the cluster at ``address`` (see the module docstring).

    ``address``: ``HOST:PORT`` of ``ray start --head``, a ``ray://`` client
    address, or None for the ``RAY_ADDRESS`` environment variable, else a Ray
    started for the run on 127.0.0.1 only (no dashboard, no usage statistics).
    """

    workers: int | None = None
    address: str | None = None
    file_mode: FileMode = "auto"
    files: Callable[[Any], Files] | None = None
    retries: int = TASK_RETRIES
    requests_per_minute: int = 0

    def run(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[tuple[int, R]]:
        ray = import_ray()
        if not items:
            return
        pace_name = f"doraemon-pace-{secrets.token_hex(6)}" if self.requests_per_minute > 0 else None
        old = announce_ray_pace(self.requests_per_minute, pace_name) if pace_name else None
        owned = not ray.is_initialized()  # a caller's own Ray session is left running
        try:
            self._connect(ray)
            # The handle keeps the named actor alive for the run.
            _pacer = start_ray_pace(ray, self.requests_per_minute, pace_name) if pace_name else None
            yield from self._run(ray, fn, items)
        finally:
            if owned and ray.is_initialized():
                ray.shutdown()
            if pace_name:
                restore_env(old)

    # -- connection -----------------------------------------------------------------------
    def _connect(self, ray: Any) -> None:
        if ray.is_initialized():
            return
        address = self.address or os.environ.get("RAY_ADDRESS") or None
        runtime_env = {"env_vars": worker_env()}
        kwargs: dict[str, Any] = {"runtime_env": runtime_env, "namespace": "doraemon",
                                  "log_to_driver": False, "configure_logging": False}
        if address is None:
            # The finding: without this Ray binds every interface and phones home.
            os.environ.update(LOOPBACK_ENV)
            _local_cluster_token()
            kwargs.update(include_dashboard=False, _node_ip_address="127.0.0.1",
                          num_cpus=self.workers or None)
        else:
            _check_reachable(address)
            if address.split("://")[-1].rsplit(":", 1)[0] in ("127.0.0.1", "localhost"):
                os.environ.update(LOOPBACK_ENV)  # else Ray swaps 127.0.0.1 for the host's address
            kwargs["address"] = address
        try:
            ray.init(**kwargs)
        except ConnectionError as exc:
            raise ServiceError(f"cannot reach the Ray cluster at {address}: {exc}; check "
                               "--ray-address (the address `ray start --head` printed)") from None

    # -- tasks ----------------------------------------------------------------------------
    def _run(self, ray: Any, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[tuple[int, R]]:
        remote = ray.remote(num_cpus=1, max_retries=self.retries, retry_exceptions=False)(_task)
        cap = self.workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        specs = [self.files(item) if self.files else Files() for item in items]
        mode = self.file_mode if self.files else "shared"
        probes = _place_probes(specs) if mode == "auto" else {}
        try:
            yield from self._loop(ray, remote, fn, items, specs, mode, probes, cap)
        finally:
            for probe in probes.values():
                Path(probe).unlink(missing_ok=True)

    def _loop(self, ray: Any, remote: Any, fn: Callable[[T], R], items: Sequence[T],
              specs: list[Files], mode: str, probes: dict[str, str],
              cap: int) -> Iterator[tuple[int, R]]:
        queue = list(range(len(items)))[::-1]
        pending: dict[Any, int] = {}
        shipped: set[int] = set()

        def submit(i: int, ship: bool) -> None:
            spec = specs[i]
            staged = _stage(spec, mode, probes, ship, ray)
            pending[remote.remote(fn, items[i], staged)] = i

        try:
            while queue or pending:
                while queue and len(pending) < cap:
                    i = queue.pop()
                    submit(i, mode == "driver" or i in shipped)
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    i = pending.pop(ref)
                    out = _result(ray, ref, self.retries)
                    if out.get("need_inputs"):
                        shipped.add(i)
                        queue.append(i)  # submitted next: it has waited longest
                        continue
                    for name, data in out["files"]:
                        write_bytes(Path(specs[i].writes or ".") / name, data,
                                    force=specs[i].force)
                    yield i, out["result"]
        except (KeyboardInterrupt, GeneratorExit):
            _cancel(ray, list(pending))
            raise
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise


def _check_reachable(address: str) -> None:
    """Fail in seconds, not after Ray's minute of retries, when nothing listens at ``address``."""
    if address == "auto":
        return
    host, _, port = address.split("://")[-1].rpartition(":")
    if not host or not port.isdigit():
        raise UsageError(f"--ray-address {address!r} is not HOST:PORT or ray://HOST:PORT")
    try:
        socket.create_connection((host, int(port)), timeout=5).close()
    except OSError as exc:
        raise ServiceError(f"cannot reach the Ray cluster at {address}: {exc.strerror or exc}; "
                           "check --ray-address (the address `ray start --head` printed) and "
                           "that the head is running") from None


def _result(ray: Any, ref: Any, retries: int) -> dict[str, Any]:
    """A task's return value; its own exception as raised on the worker (a DoraemonError keeps
    its exit code); a worker lost more often than Ray retries is a service error (exit 4)."""
    try:
        return dict(ray.get(ref))
    except ray.exceptions.RayTaskError as exc:
        cause = getattr(exc, "cause", None)
        if isinstance(cause, BaseException):
            raise cause from None
        raise
    except (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError) as exc:
        raise ServiceError(f"a Ray worker running a task died {retries + 1} times "
                           f"({type(exc).__name__}); check the nodes' memory and logs "
                           "(ray logs), then run again") from None


def _cancel(ray: Any, refs: list[Any]) -> None:
    """Cancel ``refs`` as Ctrl-C does locally: a KeyboardInterrupt in each running task,
    which finishes its episode as interrupted; wait a little for them to do so."""
    for ref in refs:
        ray.cancel(ref, force=False)
    if refs:
        ray.wait(refs, num_returns=len(refs), timeout=CANCEL_GRACE_S)


def _place_probes(specs: list[Files]) -> dict[str, str]:
    """A probe file in each output folder: a task that sees it shares the driver's folder."""
    probes: dict[str, str] = {}
    for spec in specs:
        if spec.writes and spec.writes not in probes:
            make_folder(spec.writes, purpose="cannot write there: ")
            probe = Path(spec.writes) / f"{PROBE_PREFIX}{secrets.token_hex(8)}"
            try:
                probe.write_bytes(b"")
            except OSError as exc:
                raise output_error(probe, exc) from None
            probes[spec.writes] = str(probe)
    return probes


@dataclass(frozen=True)
class _Staged:
    """What a task gets besides its item: how to find its inputs and where to write."""

    mode: str
    reads: tuple[tuple[str, int, int], ...] = ()  # path, size, mtime_ns as the driver sees them
    blobs: tuple[Any, ...] = ()  # ObjectRefs of the input bytes (driver mode, or a shipped retry)
    writes: str | None = None
    probe: str | None = None


def _stage(spec: Files, mode: str, probes: dict[str, str], ship: bool, ray: Any) -> _Staged:
    if mode == "shared":
        return _Staged("shared")
    reads = []
    for p in spec.reads:
        st = os.stat(check_input(p))  # a FIFO is refused here, not waited on by read_bytes
        reads.append((p, st.st_size, st.st_mtime_ns))
    blobs = tuple(ray.put(_read(p)) for p in spec.reads) if ship else ()
    return _Staged(mode, tuple(reads), blobs, spec.writes, probes.get(spec.writes or ""))


def _read(path: str) -> bytes:
    with open_input(path) as fh:
        return fh.read()


def _task(fn: Callable[[Any], Any], item: Any, staged: _Staged) -> dict[str, Any]:
    """One item on a worker: in place when the paths are shared, else in a temp folder."""
    if staged.mode == "shared":
        return {"result": fn(item), "files": []}
    sees_inputs = all(_same_stat(p, size, mtime) for p, size, mtime in staged.reads)
    sees_out = staged.writes is None or (staged.probe is not None and os.path.exists(staged.probe))
    if staged.mode == "auto" and sees_inputs and sees_out:
        return {"result": fn(item), "files": []}
    if not sees_inputs and staged.reads and not staged.blobs:
        return {"need_inputs": True}
    import ray

    tmp = Path(tempfile.mkdtemp(prefix="doraemon-ray-"))
    try:
        swap: dict[str, str] = {}
        if not sees_inputs or staged.mode == "driver":
            for k, ((path, _, _), ref) in enumerate(zip(staged.reads, staged.blobs, strict=True)):
                local = tmp / "in" / str(k) / Path(path).name
                local.parent.mkdir(parents=True)
                data = ref if isinstance(ref, bytes) else ray.get(ref)
                local.write_bytes(data)
                swap[path] = str(local)
        out_dir = tmp / "out"
        if staged.writes is not None and (not sees_out or staged.mode == "driver"):
            out_dir.mkdir()
            swap[staged.writes] = str(out_dir)
        result = fn(_replace(item, swap))
        files = []
        if out_dir.is_dir():
            for f in sorted(out_dir.iterdir()):
                if f.is_file() and not f.name.endswith((PARTIAL_SUFFIX, CLAIM_SUFFIX)):
                    files.append((f.name, f.read_bytes()))
        back = {new: old for old, new in swap.items()}
        return {"result": _restore(result, back), "files": files}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _same_stat(path: str, size: int, mtime_ns: int) -> bool:
    try:
        st = os.stat(path)
    except OSError:
        return False
    return st.st_size == size and st.st_mtime_ns == mtime_ns


def _replace(obj: Any, swap: dict[str, str]) -> Any:
    """``obj`` with every string equal to a key of ``swap`` replaced (tuples, lists, dicts
    and dataclasses are rebuilt)."""
    if isinstance(obj, str):
        return swap.get(obj, obj)
    if isinstance(obj, tuple):
        return tuple(_replace(v, swap) for v in obj)
    if isinstance(obj, list):
        return [_replace(v, swap) for v in obj]
    if isinstance(obj, dict):
        return {k: _replace(v, swap) for k, v in obj.items()}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.replace(obj, **{f.name: _replace(getattr(obj, f.name), swap)
                                           for f in dataclasses.fields(obj) if f.init})
    return obj


def _restore(obj: Any, back: dict[str, str]) -> Any:
    """``obj`` with the worker's temp paths inside any string put back to the driver's
    (tuples, lists, dicts and dataclasses are rebuilt)."""
    if isinstance(obj, str):
        for new, old in back.items():
            obj = obj.replace(new, old)
        return obj
    if isinstance(obj, tuple):
        return tuple(_restore(v, back) for v in obj)
    if isinstance(obj, list):
        return [_restore(v, back) for v in obj]
    if isinstance(obj, dict):
        return {k: _restore(v, back) for k, v in obj.items()}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):  # a record job's summary
        return dataclasses.replace(obj, **{f.name: _restore(getattr(obj, f.name), back)
                                           for f in dataclasses.fields(obj) if f.init})
    return obj
