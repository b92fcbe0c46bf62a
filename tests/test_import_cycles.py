"""No import circle among the modules of doraemon_replay, recorders and evaluators.

The graph is grimp's (import-linter's own): every import counts, the lazy ones inside
functions and the ``TYPE_CHECKING`` ones too, since each says one module needs the other.
"""

from __future__ import annotations

import grimp

PACKAGES = ("doraemon_replay", "recorders", "evaluators")

def cycles(graph: grimp.ImportGraph) -> list[list[str]]:
    """One shortest circle through each direct import that is part of one, deduplicated."""
    found: dict[frozenset[str], list[str]] = {}
    for importer in sorted(graph.modules):
        for imported in sorted(graph.find_modules_directly_imported_by(importer)):
            back = graph.find_shortest_chain(importer=imported, imported=importer)
            if back is not None:
                circle = [importer, *back]
                found.setdefault(frozenset(circle), circle)
    return sorted(found.values())


def test_cycles_finds_a_circle_and_only_the_circle() -> None:
    graph = grimp.ImportGraph()
    for importer, imported in (("p.a", "p.b"), ("p.b", "p.c"), ("p.c", "p.a"), ("p.c", "p.d")):
        graph.add_import(importer=importer, imported=imported)
    found = cycles(graph)
    assert [set(c) for c in found] == [{"p.a", "p.b", "p.c"}]
    assert found[0][0] == found[0][-1]


def test_the_packages_have_no_import_cycle() -> None:
    graph = grimp.build_graph(*PACKAGES, cache_dir=None)
    assert "recorders.ros2_import" in graph.modules and "evaluators" in graph.modules
    found = cycles(graph)
    assert not found, "import circles (each: importer -> ... -> importer):\n" + "\n".join(
        " -> ".join(c) for c in found)
