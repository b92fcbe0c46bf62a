"""The README's Numbers table is generated from the committed ``bench/results.json``."""

from __future__ import annotations

import json

from bench import readme_table


def test_readme_numbers_equal_bench_results():
    results = json.loads(readme_table.RESULTS.read_text())
    block = readme_table.readme_block(readme_table.README.read_text())
    assert block == readme_table.table(results), (
        "README Numbers table != bench/results.json: run 'python bench/readme_table.py --write'")


def test_results_name_the_machine_and_every_row_has_its_figures():
    results = json.loads(readme_table.RESULTS.read_text())
    machine = results["_machine"]
    assert machine["cores"] and machine["cpu"] and machine["python"]
    assert machine["libraries"]["numpy"] and machine["libraries"]["mcap"]
    missing = [n for _, _, names, _ in readme_table.ROWS for n in names if n not in results]
    assert not missing, f"bench/results.json lacks {missing}"
    for name, fig in results.items():
        if not name.startswith("_"):
            assert set(fig) == {"value", "unit"} and isinstance(fig["value"], float | int), name
