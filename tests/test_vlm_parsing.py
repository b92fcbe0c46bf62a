"""Answer parsing: never crashes, never guesses the first integer anywhere."""

from __future__ import annotations

import json

from hypothesis import given, settings
from hypothesis import strategies as st

from doraemon_replay.vlm.knowledge import graph_from_answer
from doraemon_replay.vlm.parsing import parse_action, parse_done

VALID = (0, 1, 2, 3, 4)


def test_strict_json_then_last_object_then_pattern():
    assert parse_action('{"action": 3}', VALID) == parse_action('{"action": 3}', VALID)
    assert parse_action('{"action": 3}', VALID).method == "json"
    text = 'Stage 1 {"note": 1}. Earlier I said {"action": 1} but finally {"action": 4}.'
    p = parse_action(text, VALID)
    assert (p.value, p.method) == (4, "last_json")
    p = parse_action("Reasoning... so action: 2", VALID)
    assert (p.value, p.method) == (2, "pattern")
    assert parse_action('```json\n{"action": "2"}\n```', VALID).value == 2
    assert parse_action('{"action": 2.0}', VALID).value == 2


def test_no_first_integer_guessing_and_recorded_reasons():
    p = parse_action("I see 3 chairs and 2 doors, going right.", VALID)
    assert p.value is None and p.method == "fallback" and "no 'action'" in p.reason
    p = parse_action('{"action": 9}', VALID)
    assert p.value is None and "not a valid choice" in p.reason
    assert parse_action('{"action": true}', VALID).value is None
    assert parse_action('{"action": "left"}', VALID).value is None
    assert parse_action("", VALID).reason == "empty answer"


def test_done_votes():
    assert parse_done('The chair is close.\n{"done": 1}').value == 1
    assert parse_done('{"done": 0}').value == 0
    assert parse_done("done: 1").value == 1
    assert parse_done('{"done": 2}').value is None
    assert parse_done("I am done with 1 step").value is None


@settings(max_examples=3000, deadline=None)
@given(st.text(max_size=300))
def test_fuzz_arbitrary_text(text):
    p = parse_action(text, VALID)
    assert p.value is None or p.value in VALID
    assert (p.value is None) == (p.method == "fallback")
    d = parse_done(text)
    assert d.value in (None, 0, 1)
    g = graph_from_answer(text, "chair")
    assert g.target and g.status in ("valid", "repaired", "fallback")


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-20, 20) | st.floats(allow_nan=True) | st.text(max_size=8),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(
        st.sampled_from(["action", "done", "target", "x", "attributes", "relations"]), children,
        max_size=4),
    max_leaves=12)


@settings(max_examples=2000, deadline=None)
@given(json_values, st.text(max_size=40), st.text(max_size=40))
def test_fuzz_json_embedded_in_text(value, before, after):
    text = before + json.dumps(value) + after
    p = parse_action(text, VALID)
    assert p.value is None or p.value in VALID
    assert parse_done(text).value in (None, 0, 1)
    assert graph_from_answer(text, "plant").target


def test_deeply_nested_json_does_not_crash():
    text = "[" * 5000 + "]" * 5000 + ' {"action": 1}'
    assert parse_action(text, VALID).value == 1
    assert parse_action("{" * 20000, VALID).value is None


def test_knowledge_graph_valid_repaired_and_fallback():
    good = json.dumps({"target": "plant", "attributes": {"description": "potted",
                       "appearance": ["green"], "usual_locations": ["desk"]},
                       "related_objects": ["desk"], "rooms": ["office"],
                       "relations": [{"subject": "plant", "relation": "on", "object": "desk"}]})
    g = graph_from_answer("Here: " + good, "plant")
    assert g.status == "valid" and g.relations[0].object == "desk"
    assert "desk" in g.keywords() and "office" in g.keywords()
    repaired = graph_from_answer(json.dumps({"target": "plant", "related_objects": "desk, shelf",
                                             "relations": [["plant", "on", "desk"], 5]}), "plant")
    assert repaired.status == "repaired" and repaired.related_objects == ("desk", "shelf")
    assert len(repaired.relations) == 1 and repaired.problems
    fallback = graph_from_answer("no idea", "tv_monitor")
    assert fallback.status == "fallback" and fallback.target == "tv monitor"
