"""Prompt text for the four roles (our own wording; numbers rounded so keys stay stable).

Every number that enters a prompt goes through :func:`num`, so a float's last
bits never change a cache key.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

# A GOAT image goal's task text: the goal is the extra image after the request's own.
GOAL_IMAGE_TASK = "the object shown in the goal image (the last image)"

SYSTEM = ("You are the navigation brain of a small indoor robot. You see its camera image "
          "and answer in the format asked for, with a short reasoning first.")


def num(x: float, digits: int = 2) -> str:
    """A float as fixed text: rounded, no negative zero."""
    value = round(float(x), digits)
    if value == 0:
        value = 0.0
    return f"{value:.{digits}f}"


def decompose_prompt(task_text: str) -> str:
    return (
        f"{SYSTEM}\n\nTask: find {task_text}.\n"
        "Break the task into a small knowledge graph. Answer with one JSON object:\n"
        '{"target": "...", "attributes": {"description": "...", "appearance": ["..."], '
        '"usual_locations": ["..."]}, "related_objects": ["..."], "rooms": ["..."], '
        '"relations": [{"subject": "...", "relation": "...", "object": "..."}]}'
    )


def caption_prompt() -> str:
    return (f"{SYSTEM}\n\nDescribe what the image shows in one or two sentences: the objects "
            "you see, how far they are, and what kind of room this is.")


def stop_prompt(task_text: str) -> str:
    return (f"{SYSTEM}\n\nTask: find {task_text}.\nIs the target in the image and within about "
            'one metre of the robot? Reason briefly, then answer {"done": 1} or {"done": 0}.')


def exec_prompt(task_text: str, candidates: Sequence[dict[str, Any]], memory: Sequence[str],
                graph_summary: str, *, precision: bool = False, stuck: bool = False) -> str:
    """The six-stage chain-of-thought prompt of Exec-VLM."""
    arrows = []
    for c in candidates:
        if int(c["id"]) == 0:
            arrows.append("0: turn around")
        else:
            arrows.append(f"{c['id']}: {num(c['r'])} m, {num(math.degrees(c['theta']), 0)} deg"
                          + (" (explored)" if c.get("explored") else ""))
    mem = "\n".join(f"- {m}" for m in memory) if memory else "- (nothing relevant yet)"
    flags = []
    if precision:
        flags.append("The target is near: moves are shortened for precision.")
    if stuck:
        flags.append("You seem stuck: prefer a direction you have not tried.")
    return (
        f"{SYSTEM}\n\nTask: find {task_text}.\n\nWhat is known about the target:\n{graph_summary}\n\n"
        f"Relevant memory (most relevant first):\n{mem}\n\n"
        f"The numbered arrows drawn on the image are the moves you can make:\n"
        + "\n".join(arrows) + "\n\n" + ("\n".join(flags) + "\n\n" if flags else "")
        + "Think in six stages, one line each:\n"
        "1. State: where am I and what do I see? Look for the target, even partly visible "
        "or far away.\n"
        "2. Memory: what do the memories say about where the target may be? Prefer recent "
        "ones; a memory's bearing is relative to where I face now (left positive).\n"
        "3. Goal: does anything in view match the target's description or related objects?\n"
        "4. Scene: could the target be in a room like this? If this is clearly a room where "
        "it cannot be, choose action 0 to turn around (or an arrow to a doorway in view).\n"
        "5. Path: which arrow brings me closer to the target or to unexplored space? Avoid "
        "explored areas unless needed.\n"
        '6. Decision: answer with one JSON object {"action": k, "target_visible": true|false} '
        "naming one arrow number. I cannot go through closed doors, windows or mirrors; I "
        "need not take stairs; I avoid dead ends unless the target is right there; if I see "
        "the target, I choose the arrow that gets closest to it."
    )


def plain_exec_prompt(task_text: str, candidates: Sequence[dict[str, Any]]) -> str:
    """The prompt without the ventral stream (a VLMnav-style baseline): no graph, no stages."""
    ids = ", ".join(str(c["id"]) for c in candidates)
    return (f"{SYSTEM}\n\nTask: find {task_text}.\nThe numbered arrows on the image are the "
            f"moves you can make ({ids}; 0 turns around). "
            'Answer with one JSON object {"action": k}.')
