"""The core-only check: no torch, no mujoco, and the evaluators still evaluate a fixture.

Run by ``make test-core`` in a venv holding only the core dependencies.
Exits non-zero on any failure, printing one line per check.
"""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    failures = 0
    passed = 0
    for heavy in ("torch", "mujoco", "gymnasium", "sentence_transformers", "rerun"):
        if importlib.util.find_spec(heavy) is not None:
            print(f"FAIL: {heavy} is installed in the core-only venv")
            failures += 1
        else:
            passed += 1
    import doraemon_replay.config
    import doraemon_replay.numeric.metrics
    import doraemon_replay.world.navgrid  # noqa: F401
    from evaluators.logs import evaluate_log

    fixtures = sorted((ROOT / "fixtures" / "golden").glob("*.mcap"))
    frozen = sorted((ROOT / "fixtures" / "golden-1.0").glob("*.mcap"))
    if not fixtures or not frozen:
        print("FAIL: no golden logs found in fixtures/golden or fixtures/golden-1.0")
        return 1
    fixtures += frozen  # format 1.0 logs keep evaluating
    for path in fixtures:
        before = failures
        got = json.loads(json.dumps(evaluate_log(path)))  # tuples as lists, as in the file
        want = json.loads(path.with_suffix(".expected.json").read_text())
        for key, value in want.items():
            ok = got[key] == value or (isinstance(value, float) and math.isclose(got[key], value))
            if not ok:
                print(f"FAIL: {path.name}: {key} = {got[key]!r}, expected {value!r}")
                failures += 1
        if failures > before:
            continue
        passed += 1
        spl = "-" if got["spl"] is None else f"{got['spl']:.3f}"  # a GOAT log's is per subgoal
        print(f"ok: {path.name}: success={got['success']} spl={spl} "
              f"path={got['path_length']:.2f} m aori_position={got['aori_position']:.3f}")
    cli = Path(sys.executable).parent / "doraemon"
    res = subprocess.run([str(cli), "eval", *map(str, fixtures), "--json"], capture_output=True,
                         text=True, timeout=600)
    try:
        rows = json.loads(res.stdout) if res.returncode == 0 else None
    except json.JSONDecodeError:
        rows = None
    if rows is None or [r["log"] for r in rows] != [p.name for p in fixtures]:
        print(f"FAIL: 'doraemon eval --json' in the core venv (exit {res.returncode}): "
              f"{res.stderr.strip()[-300:]}")
        failures += 1
    else:
        passed += 1
        print(f"ok: doraemon eval --json gave {len(rows)} rows without torch or mujoco")
    for mod in ("mujoco", "torch"):
        if mod in sys.modules:
            print(f"FAIL: evaluating a fixture imported {mod}")
            failures += 1
        else:
            passed += 1
    print(f"core-only: {passed} passed, {failures} failed")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
