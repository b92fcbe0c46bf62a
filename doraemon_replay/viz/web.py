"""Serving recordings to Rerun's web viewer on 127.0.0.1, for headless robots and servers.

The ``rerun`` binary of rerun-sdk does the serving (``--serve-web`` with
``--bind``: the Python SDK cannot choose the address): one HTTP port for the
viewer page, one gRPC port for the data.
"""

from __future__ import annotations

import contextlib
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from urllib.parse import quote

from doraemon_replay.errors import InputError, UsageError
from doraemon_replay.viz.analytics import rerun_env

HOST = "127.0.0.1"


def rerun_binary() -> str:
    """The viewer binary shipped with rerun-sdk (not its Python wrapper, which forks)."""
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).parent / "rerun"
        if exe.exists():
            return str(exe)
    except ImportError:
        pass
    found = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
    if found is None:
        raise UsageError("the web viewer needs the rerun CLI: pip install 'doraemon-replay[viz]'")
    return found


def viewer_url(port: int, grpc_port: int, host: str = HOST, step: int = 0) -> str:
    """The page to open: the viewer, told where its data is and, by the ``#when=`` fragment
    (Rerun 0.47 keeps no play state in a blueprint), to put its time cursor on ``step``."""
    data = f"rerun+http://{host}:{grpc_port}/proxy"
    return f"http://{host}:{port}/?url={quote(data, safe='')}#when=step@{int(step)}"


def tunnel_line(port: int, grpc_port: int) -> str:
    return (f"ssh -N -L {port}:{HOST}:{port} -L {grpc_port}:{HOST}:{grpc_port} "
            f"USER@{socket.gethostname()}")


def check_free(port: int, flag: str) -> None:
    if not 1 <= port <= 65535:
        raise UsageError(f"{flag} {port}: a port is 1..65535")
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((HOST, port))
        except OSError:
            raise UsageError(f"port {port} on {HOST} is in use; pass another {flag}") from None


def _listening(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.2)
        return s.connect_ex((HOST, port)) == 0


def _die_with_parent() -> None:
    """In the server's child process (Linux): SIGTERM when the viewer's process dies, even by
    SIGKILL, so no orphaned server keeps serving (and spinning) after its viewer is gone."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # 1: PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


@contextlib.contextmanager
def serving(recordings: Sequence[Path], *, port: int, grpc_port: int, quiet: bool = True,
            timeout: float = 30.0) -> Iterator[subprocess.Popen[bytes]]:
    """Serve ``recordings`` until the block ends; the server is always stopped."""
    check_free(port, "--port")
    check_free(grpc_port, "--grpc-port")
    out = subprocess.DEVNULL if quiet else None
    proc = subprocess.Popen(
        [rerun_binary(), "--serve-web", *map(str, recordings), "--bind", HOST,
         "--web-viewer-port", str(port), "--port", str(grpc_port)],
        stdin=subprocess.DEVNULL, stdout=out, stderr=out, env=rerun_env(),  # no analytics
        start_new_session=True,  # our Ctrl-C handling stops it, not the terminal's signal
        preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None)
    try:
        deadline = time.monotonic() + timeout
        while not (_listening(port) and _listening(grpc_port)):
            if proc.poll() is not None:
                raise InputError(f"the rerun web server exited at start (code {proc.returncode});"
                                 " rerun with --debug to see its output")
            if time.monotonic() > deadline:
                raise InputError(f"the rerun web server did not listen on {HOST}:{port} and "
                                 f":{grpc_port} within {timeout:.0f} s")
            time.sleep(0.1)
        yield proc
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
