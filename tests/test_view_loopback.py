"""`view --web` and `view --save` connect to nothing beyond the loopback (issue 30, finding 8).

Each runs in a network namespace that has only ``lo``, under ``strace -f -e trace=connect``,
as a returning Rerun user (an ``analytics.json`` from an earlier session, analytics on:
Rerun sends nothing in a user's first session). Before the fix, the ``rerun --serve-web``
the CLI starts asked the DNS resolver for Rerun's analytics endpoint.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = sorted((ROOT / "fixtures" / "golden").glob("*.mcap"))
PORT, GRPC_PORT = 19876, 19877  # free in a fresh namespace
SERVE_S = 12  # long enough for Rerun's analytics to flush (every 2 s) and send
CONNECT = re.compile(r"connect\(\d+, \{sa_family=(?P<family>AF_\w+)(?P<rest>.*?)\}?, \d+\) = ")
LOOPBACK = ('inet_addr("127.0.0.1")', 'inet_pton(AF_INET6, "::1"', "::1")


def _namespace() -> list[str]:
    """The command prefix that runs a command with only a loopback network, or a skip."""
    if not sys.platform.startswith("linux"):
        pytest.skip("network namespaces are Linux's")
    for tool in ("unshare", "ip", "strace"):
        if shutil.which(tool) is None:
            pytest.skip(f"{tool} is not installed (apt-get install -y strace iproute2 util-linux)")
    prefix = ["unshare", "-n"] if os.geteuid() == 0 else ["unshare", "-r", "-n"]
    probe = subprocess.run([*prefix, "sh", "-c", "ip link set lo up && strace -qq -e "
                            "trace=connect true"], capture_output=True, text=True, timeout=30)
    if probe.returncode != 0:
        pytest.skip(f"cannot make a loopback-only network namespace with strace here: "
                    f"{(probe.stderr or probe.stdout).strip()[:200]}")
    return prefix


def _returning_rerun_user(home: Path) -> None:
    """A HOME whose Rerun analytics config says: analytics on, not the first session."""
    config = home / ".config" / "rerun"
    config.mkdir(parents=True)
    (config / "analytics.json").write_text(json.dumps({
        "analytics_enabled": True, "analytics_id": "0123456789abcdef0123456789abcdef",
        "metadata": {}, "config_file_path": str(config / "analytics.json"),
        "data_dir_path": str(home / ".local" / "share" / "rerun" / "analytics")}))


def _traced(tmp_path: Path, cli_args: list[str], *, stop_after_s: int | None
            ) -> tuple[subprocess.CompletedProcess[str], list[str]]:
    """Run the CLI traced in the namespace; SIGINT after ``stop_after_s`` (a server)."""
    prefix = _namespace()
    home = tmp_path / "home"
    _returning_rerun_user(home)
    trace = tmp_path / "connect.trace"
    env = {k: v for k, v in os.environ.items()
           if k not in ("CI", "FORCE_RERUN_ANALYTICS") and not k.startswith(("XDG_", "RERUN"))}
    env.update(HOME=str(home), PYTHONPATH=str(ROOT),
               MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    cli = [sys.executable, "-m", "doraemon_replay.cli.main", *cli_args]
    if stop_after_s is not None:
        cli = ["timeout", "--preserve-status", "-s", "INT", "-k", "90", str(stop_after_s), *cli]
    script = 'ip link set lo up && exec strace -f -qq -e trace=connect -o "$0" "$@"'
    proc = subprocess.run([*prefix, "sh", "-c", script, str(trace), *cli], capture_output=True,
                          text=True, env=env, cwd=ROOT, timeout=300)
    return proc, trace.read_text().splitlines() if trace.exists() else []


def _beyond_loopback(lines: list[str]) -> list[str]:
    out = []
    for line in lines:
        m = CONNECT.search(line)
        if m is None:
            continue
        family, rest = m.group("family"), m.group("rest")
        if family in ("AF_UNIX", "AF_NETLINK", "AF_UNSPEC"):
            continue  # local to this machine (AF_UNSPEC dissolves a socket's association)
        if family in ("AF_INET", "AF_INET6") and any(s in rest for s in LOOPBACK):
            continue
        out.append(line)
    return out


def _loopback(lines: list[str]) -> list[str]:
    return [ln for ln in lines if CONNECT.search(ln) and any(s in ln for s in LOOPBACK)]


def test_view_web_connects_to_the_loopback_only(tmp_path):
    proc, lines = _traced(tmp_path, ["view", str(GOLDEN[0]), "--web", "--port", str(PORT),
                                     "--grpc-port", str(GRPC_PORT)], stop_after_s=SERVE_S)
    assert "Ctrl-C stops the server" in proc.stdout, (proc.stdout, proc.stderr)
    assert proc.returncode == 130, (proc.returncode, proc.stderr)
    assert _loopback(lines), "\n".join(lines[:20])  # the trace saw the server's own ports
    assert _beyond_loopback(lines) == [], "\n".join(_beyond_loopback(lines)[:10])


def test_view_save_connects_to_nothing_beyond_the_loopback(tmp_path):
    rrd = tmp_path / "v.rrd"
    proc, lines = _traced(tmp_path, ["view", str(GOLDEN[0]), "--save", str(rrd)],
                          stop_after_s=None)
    assert proc.returncode == 0 and rrd.stat().st_size > 1000, proc.stderr
    assert _beyond_loopback(lines) == [], "\n".join(_beyond_loopback(lines)[:10])


def test_every_rerun_process_gets_analytics_off(monkeypatch):
    """The mechanism, for rerun-sdk 0.47: ``CI`` set (any value) turns Rerun's analytics off;
    the SDK's environment is put back after the block."""
    from doraemon_replay.viz.analytics import analytics_off, rerun_env

    monkeypatch.delenv("CI", raising=False)
    assert rerun_env()["CI"] == "1" and rerun_env({"CI": "true"})["CI"] == "true"
    with analytics_off():
        assert os.environ["CI"] == "1"
    assert "CI" not in os.environ
