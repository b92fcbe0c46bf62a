"""The README's success figures, reproduced: episodes recorded by ``doraemon record``, counted
by ``doraemon eval`` (not part of ``make bench``: 40 episodes take minutes).

Example:

    python bench/success_rate.py                       # houses 0-9, episodes 0-3, 320x180
    python bench/success_rate.py --houses 0-4          # the 20 episodes of tests/test_agent.py

Prints ``N of M episodes reached the target`` with the VLM backend the logs name.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _doraemon(*args: str) -> str:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
    env.setdefault("MUJOCO_GL", "egl")
    return subprocess.run([sys.executable, "-m", "doraemon_replay.cli.main", *args], check=True,
                          capture_output=True, text=True, env=env).stdout


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--houses", default="0-9", help="house seeds, FIRST-LAST (default 0-9)")
    p.add_argument("--episodes", type=int, default=4, help="episodes per house (default 4)")
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=180)
    p.add_argument("--workers", type=int, default=1)
    args = p.parse_args(argv)
    first, _, last = args.houses.partition("-")
    houses = range(int(first), int(last or first) + 1)
    with tempfile.TemporaryDirectory() as tmp:
        for h in houses:
            _doraemon("record", "--house-seed", str(h), "--episodes", str(args.episodes),
                      "--set", f"sim.width={args.width}", "--set", f"sim.height={args.height}",
                      "--workers", str(args.workers), "--out", tmp)
        rows = json.loads(_doraemon("eval", *sorted(map(str, Path(tmp).glob("*.mcap"))),
                                    "--no-paper-aori", "--json"))
    wins = sum(1 for r in rows if r["success"])
    backends = sorted({str(r["vlm_backend"]) for r in rows})
    print(f"{wins} of {len(rows)} episodes reached the target (houses {args.houses}, episodes "
          f"0-{args.episodes - 1}, {args.width}x{args.height}, vlm {', '.join(backends)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
