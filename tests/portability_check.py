"""Does a log replay, evaluate and re-record the same under another CPU's kernels?

The kernels a library picks by CPU are forced through their environment variables, each in
a fresh process: OpenBLAS's (``OPENBLAS_CORETYPE``), numpy's SIMD dispatch
(``NPY_DISABLE_CPU_FEATURES``) and torch's (``ATEN_CPU_CAPABILITY``). Under each, every
log must replay strictly (``doraemon replay``, exit 0) and ``doraemon eval --json`` must
print exactly what it prints under the default kernels.

Used by ``tests/test_portability.py`` (every setting) and by ``.ci/run`` (two OpenBLAS
kernels), as::

    python tests/portability_check.py --kernels Sandybridge,Nehalem
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = sorted((ROOT / "fixtures" / "golden").glob("*.mcap"))
# Houses no other test records, two episodes each, at 320x180 (the fresh recordings).
FRESH_HOUSES = "21,22,23"
FRESH_FLAGS = ["--episodes", "2", "--max-steps", "30", "--set", "sim.width=320",
               "--set", "sim.height=180"]

OPENBLAS = ("Zen", "Sandybridge", "Nehalem", "Prescott", "Core2", "Atom")
SETTINGS: dict[str, dict[str, str]] = {
    **{f"OPENBLAS_CORETYPE={k}": {"OPENBLAS_CORETYPE": k} for k in OPENBLAS},
    "NPY_DISABLE_CPU_FEATURES=X86_V3": {"NPY_DISABLE_CPU_FEATURES": "X86_V3"},
    "ATEN_CPU_CAPABILITY=default": {"ATEN_CPU_CAPABILITY": "default"},
    "OPENBLAS_NUM_THREADS=1": {"OPENBLAS_NUM_THREADS": "1"},
}
# What the machine may set for itself (see the workplace notes): never inherited here, so
# "default" means the library's own choice for this CPU.
_KERNEL_VARS = ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE", "NPY_DISABLE_CPU_FEATURES",
                "ATEN_CPU_CAPABILITY", "OPENBLAS_NUM_THREADS")


def env_with(extra: Mapping[str, str]) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in _KERNEL_VARS}
    env.update(PYTHONPATH=str(ROOT), MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"),
               HF_HUB_OFFLINE="1", TRANSFORMERS_OFFLINE="1", **extra)
    return env


def cli(args: Sequence[str], extra: Mapping[str, str] | None = None,
        timeout: float = 900) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "doraemon_replay.cli.main", *args],
                          capture_output=True, text=True, timeout=timeout,
                          env=env_with(extra or {}), cwd=ROOT)


def record_fresh(out: Path, extra: Mapping[str, str] | None = None) -> list[Path]:
    res = cli(["record", "--house-seeds", FRESH_HOUSES, *FRESH_FLAGS, "--out", str(out)], extra)
    if res.returncode != 0:
        raise RuntimeError(f"record failed ({res.returncode}): {res.stderr[-2000:]}")
    logs = sorted(out.glob("*.mcap"))
    if len(logs) != 6:
        raise RuntimeError(f"record wrote {len(logs)} logs, not 6: {res.stdout[-1000:]}")
    return logs


def evaluate(logs: Sequence[Path], extra: Mapping[str, str] | None = None) -> str:
    res = cli(["eval", *map(str, logs), "--json"], extra)
    if res.returncode != 0:
        raise RuntimeError(f"eval failed ({res.returncode}): {res.stderr[-2000:]}")
    return res.stdout


def check(logs: Sequence[Path], extra: Mapping[str, str], baseline: str) -> list[str]:
    """What differs under ``extra``: nothing, or one line per problem."""
    problems = []
    res = cli(["replay", *map(str, logs)], extra)
    if res.returncode != 0:
        problems.append(f"replay exit {res.returncode}: "
                        + " | ".join(line for line in res.stdout.splitlines()
                                     if "DIVERGED" in line or "differs" in line)[:2000]
                        + res.stderr[-500:])
    if evaluate(logs, extra) != baseline:
        problems.append("eval --json differs from the default kernels' output")
    return problems


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kernels", default="Sandybridge,Nehalem",
                    help="OpenBLAS core types to try (comma-separated)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="portability-") as tmp:
        logs = [*GOLDEN, *record_fresh(Path(tmp) / "fresh")]
        baseline = evaluate(logs)
        failed = 0
        for kernel in args.kernels.split(","):
            problems = check(logs, {"OPENBLAS_CORETYPE": kernel}, baseline)
            print(f"OPENBLAS_CORETYPE={kernel}: {len(logs)} logs "
                  + ("replay strictly, eval unchanged" if not problems else "; ".join(problems)))
            failed += bool(problems)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
