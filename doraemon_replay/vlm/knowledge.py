"""The task knowledge graph (CoDe-VLM's output), its schema, repair and fallback.

A graph is a target node with attributes (description, appearance, usual
locations), related objects and rooms, and relations (subject, relation,
object). An answer that fails the schema is repaired where the intent is
clear (a string where a list belongs, a relation given as a list); when the
target itself is missing it falls back to a category-only graph. Either way
the status and the reasons are recorded.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from doraemon_replay.vlm.parsing import parse_json_object


@dataclass(frozen=True)
class Relation:
    subject: str
    relation: str
    object: str


@dataclass(frozen=True)
class KnowledgeGraph:
    target: str
    description: str = ""
    appearance: tuple[str, ...] = ()
    usual_locations: tuple[str, ...] = ()
    related_objects: tuple[str, ...] = ()
    rooms: tuple[str, ...] = ()
    relations: tuple[Relation, ...] = ()
    status: str = "valid"  # "valid" | "repaired" | "fallback"
    problems: tuple[str, ...] = field(default=())

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def keywords(self) -> tuple[str, ...]:
        """The words retrieval matches node keywords against: target, related objects, rooms."""
        cached = self.__dict__.get("_keywords")  # a graph is frozen: worked out once
        if cached is None:
            cached = self._keywords_of()
            object.__setattr__(self, "_keywords", cached)
        return cached

    def _keywords_of(self) -> tuple[str, ...]:
        words = [self.target, *self.related_objects, *self.rooms, *self.usual_locations]
        seen: dict[str, None] = {}
        for w in words:
            w = w.strip().lower().replace("_", " ")
            if w:
                seen.setdefault(w, None)
        return tuple(seen)

    def summary(self) -> str:
        """A few lines for the exec prompt."""
        cached = self.__dict__.get("_summary")
        if cached is None:
            cached = self._summary_of()
            object.__setattr__(self, "_summary", cached)
        return cached

    def _summary_of(self) -> str:
        lines = [f"target: {self.target}"]
        if self.description:
            lines.append(f"description: {self.description}")
        if self.appearance:
            lines.append("appearance: " + ", ".join(self.appearance))
        if self.usual_locations or self.rooms:
            lines.append("usually in: " + ", ".join(dict.fromkeys(self.usual_locations + self.rooms)))
        if self.related_objects:
            lines.append("often near: " + ", ".join(self.related_objects))
        for r in self.relations[:6]:
            lines.append(f"{r.subject} {r.relation} {r.object}")
        return "\n".join(lines)


def category_graph(category: str, problems: tuple[str, ...] = ()) -> KnowledgeGraph:
    """The fallback: the category alone."""
    return KnowledgeGraph(target=category.replace("_", " "), status="fallback", problems=problems)


def _str_list(value: Any, name: str, problems: list[str]) -> tuple[str, ...]:
    if value is None:
        return ()
    if isinstance(value, str):
        problems.append(f"{name} was a string, not a list")
        return tuple(s.strip() for s in value.split(",") if s.strip())
    if isinstance(value, list):
        out = tuple(str(v).strip() for v in value if isinstance(v, str | int | float) and str(v).strip())
        if len(out) != len(value):
            problems.append(f"{name} had non-text items")
        return out
    problems.append(f"{name} had type {type(value).__name__}")
    return ()


def graph_from_answer(text: str, category: str) -> KnowledgeGraph:
    """Validate (and if needed repair) a CoDe-VLM answer into a graph."""
    data, _ = parse_json_object(text)
    if data is None:
        return category_graph(category, ("no JSON object in the answer",))
    problems: list[str] = []
    target = data.get("target")
    if isinstance(target, dict):
        target = target.get("name")
    if not isinstance(target, str) or not target.strip():
        return category_graph(category, ("no target in the answer",))
    attrs = data.get("attributes", {})
    if not isinstance(attrs, dict):
        problems.append("attributes was not an object")
        attrs = {}
    description = attrs.get("description", "")
    if not isinstance(description, str):
        problems.append("description was not text")
        description = str(description)
    relations: list[Relation] = []
    raw_rel = data.get("relations", [])
    if not isinstance(raw_rel, list):
        problems.append("relations was not a list")
        raw_rel = []
    for item in raw_rel:
        if isinstance(item, dict) and all(isinstance(item.get(k), str) for k in
                                          ("subject", "relation", "object")):
            relations.append(Relation(item["subject"], item["relation"], item["object"]))
        elif isinstance(item, list) and len(item) == 3 and all(isinstance(v, str) for v in item):
            problems.append("a relation was a list")
            relations.append(Relation(*item))
        else:
            problems.append("a relation was dropped")
    graph = KnowledgeGraph(
        target=target.strip(), description=description.strip(),
        appearance=_str_list(attrs.get("appearance"), "appearance", problems),
        usual_locations=_str_list(attrs.get("usual_locations"), "usual_locations", problems),
        related_objects=_str_list(data.get("related_objects"), "related_objects", problems),
        rooms=_str_list(data.get("rooms"), "rooms", problems),
        relations=tuple(relations),
        status="repaired" if problems else "valid", problems=tuple(problems),
    )
    return graph
