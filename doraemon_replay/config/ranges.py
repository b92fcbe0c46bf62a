"""The documented range or set of values of every configuration field.

:data:`RANGES` is keyed by dotted field name (``retrieval.top_k``). Every
:class:`~doraemon_replay.config.Config` is checked against it when it is
built, whether it comes from a preset, a stored config (a log's metadata, a
file) or ``--set``: a value outside its range is a usage error naming the
field and the range. ``docs/config-ranges.md`` is this table as a page
(``python -m doraemon_replay.config.ranges`` writes it; a test keeps it true).
A new config field needs an entry here (a test checks that every field has one).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import sys
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from doraemon_replay.errors import ConfigError

if TYPE_CHECKING:
    # Any dataclass, not ``Config`` itself: ``config`` imports this module to check every
    # config it builds, so naming ``Config`` here would close an import circle.
    from _typeshed import DataclassInstance


@dataclass(frozen=True)
class Span:
    """A closed interval ``[lo, hi]``; ``open_lo`` makes it ``(lo, hi]`` (a positive value)."""

    lo: float
    hi: float
    open_lo: bool = False
    why: str = ""

    def holds(self, value: Any) -> bool:
        if isinstance(value, bool) or not isinstance(value, int | float):
            return False
        if isinstance(value, float) and not math.isfinite(value):
            return False
        return (self.lo < value if self.open_lo else self.lo <= value) and value <= self.hi

    def describe(self) -> str:
        return f"{'(' if self.open_lo else '['}{self.lo:g}, {self.hi:g}]"


@dataclass(frozen=True)
class OneOf:
    """One of a set of values."""

    values: tuple[Any, ...]
    why: str = ""

    def holds(self, value: Any) -> bool:
        for v in self.values:  # a loop, not any(generator): every config built checks these
            if value == v and type(value) is type(v):
                return True
        return False

    def describe(self) -> str:
        return "one of " + ", ".join(str(v) for v in self.values)


@dataclass(frozen=True)
class AnyText:
    """Any string (a name the backend interprets)."""

    why: str = ""

    def holds(self, value: Any) -> bool:
        return isinstance(value, str)

    def describe(self) -> str:
        return "any text"


Rule = Span | OneOf | AnyText
BOOL = OneOf((True, False))
PI = math.pi


def positive(hi: float, why: str = "") -> Span:
    return Span(0.0, hi, open_lo=True, why=why)


def between(lo: float, hi: float, why: str = "") -> Span:
    return Span(lo, hi, why=why)


RANGES: dict[str, Rule] = {
    "preset": OneOf(("paper", "authors_code"), "the preset the config started from"),
    # sim: the body, its camera and its clock
    "sim.width": between(64, 4096, "pixels"),
    "sim.height": between(36, 4096, "pixels"),
    "sim.hfov_deg": between(10, 170, "degrees of horizontal field of view"),
    "sim.camera_height": positive(3.0, "metres above the floor"),
    "sim.camera_pitch": between(-PI / 2, PI / 2, "radians, negative looks down"),
    "sim.agent_radius": between(0.05, 1.0, "metres"),
    "sim.agent_height": positive(3.0, "metres"),
    "sim.linear_speed": positive(10.0, "m/s for the sim clock"),
    "sim.angular_speed": positive(10.0, "rad/s for the sim clock"),
    "sim.decision_time": between(0, 600, "seconds added to every step"),
    "sim.max_steps": between(1, 100_000, "steps per episode"),
    "sim.slide": BOOL,
    "sim.shadows": BOOL,
    "sim.grid_resolution": between(0.01, 0.5, "metres per occupancy cell"),
    "sim.probe_step": between(0.001, 0.5, "metres between collision probes"),
    "sim.clearance_margin": between(0, 0.5, "metres"),
    # success
    "success.mode": OneOf(("viewpoint", "object_distance")),
    "success.distance": positive(10.0, "metres"),
    "success.viewpoint_radius": positive(10.0, "metres"),
    "success.min_visible_pixels": between(0, 10_000_000, "pixels"),
    # proposer
    "proposer.rotation_bins": between(4, 720, "candidate headings per full turn"),
    "proposer.fov_scale": positive(3.0, "candidate rays span +-fov_scale * hfov / 2"),
    "proposer.min_action_dist": positive(10.0, "metres"),
    "proposer.max_action_dist": positive(10.0, "metres"),
    "proposer.clip_frac": positive(1.0, "fraction of the free distance"),
    "proposer.min_arrow_length": between(0, 10, "metres"),
    "proposer.navigable_height_tol": positive(2.0, "metres"),
    "proposer.turn_around_cooldown": between(0, 1000, "steps"),
    "proposer.explore_threshold": between(1, 1000, "visits"),
    "proposer.exploration_resolution": between(0.001, 0.5, "metres per cell"),
    "proposer.explored_frac": positive(1.0, "fraction of a ray"),
    "proposer.ray_thickness": positive(5.0, "metres"),
    "proposer.min_arrow_spacing_deg": between(0, 180, "degrees"),
    "proposer.min_obstacle_clearance": between(0, 5, "metres"),
    "proposer.short_arrow_rule": OneOf(("free_distance", "length")),
    # memory (dorsal stream)
    "memory.update_interval": between(1, 1000, "steps between memory nodes"),
    "memory.sample_distance": positive(100.0, "metres"),
    "memory.connect_distance": positive(100.0, "metres"),
    "memory.spatial_weight": between(0, 1, "weight of the spatial distance"),
    "memory.l2_threshold": positive(100.0, "linkage threshold"),
    "memory.adaptive_high_factor": positive(10.0, "threshold factor"),
    "memory.adaptive_high_count": between(0, 1_000_000, "observations"),
    "memory.adaptive_low_factor": positive(10.0, "threshold factor"),
    "memory.adaptive_low_count": between(0, 1_000_000, "observations"),
    "memory.room_cluster_distance": positive(100.0, "metres"),
    "memory.rebuild_interval": between(1, 1000, "steps between hierarchy rebuilds"),
    "memory.caption_words": between(1, 1000, "words"),
    # retrieval
    "retrieval.w_sem": between(0, 1, "score weight"),
    "retrieval.w_spa": between(0, 1, "score weight"),
    "retrieval.w_key": between(0, 1, "score weight"),
    "retrieval.w_time": between(0, 1, "score weight"),
    "retrieval.semantic_form": OneOf(("normalized", "cosine")),
    "retrieval.spatial_form": OneOf(("exp", "inverse")),
    "retrieval.spatial_scale": positive(1000.0, "metres"),
    "retrieval.time_form": OneOf(("exp", "inverse_steps")),
    "retrieval.time_scale": positive(1e6, "seconds"),
    "retrieval.time_rate": between(0, 100, "per step"),
    "retrieval.beam_width": between(1, 100, "nodes kept per level"),
    "retrieval.top_k": between(1, 1000, "nodes retrieved"),
    "retrieval.failure_threshold": between(0, 1, "score"),
    # stuck detection (Nav-Ensurance)
    "stuck.rule": OneOf(("consecutive", "rolling_mean")),
    "stuck.unit": OneOf(("steps", "memory_nodes")),
    "stuck.window": between(2, 1000, "steps (or memory nodes) per window"),
    "stuck.consecutive": between(1, 1000, "windows"),
    "stuck.rolling_windows": between(1, 1000, "windows"),
    "stuck.score_threshold": between(0, 100, "points"),
    "stuck.eta_threshold": between(0, 1, "net / path length"),
    "stuck.eta_points": between(0, 100, "points"),
    "stuck.area_gain_threshold": between(0, 1e4, "square metres"),
    "stuck.area_points": between(0, 100, "points"),
    "stuck.area_cell": between(0.01, 10, "metres"),
    "stuck.rho_threshold": between(0, 1e4, "rad/m"),
    "stuck.rho_path_max": between(0, 100, "metres"),
    "stuck.rho_points": between(0, 100, "points"),
    # escapes
    "escape.corner_turn": between(0, 2 * PI, "radians"),
    "escape.backward_step": between(0, 5, "metres"),
    "escape.random_turn_max": between(0, PI, "radians"),
    "escape.sidestep": between(0, 5, "metres"),
    # precision mode and stopping
    "precision.gamma_step": positive(1.0, "fraction of a move"),
    "precision.min_step": between(0, 10, "metres"),
    "precision.trigger": OneOf(("first_vote", "exec_visible", "either")),
    "precision.off_after_negative_votes": between(0, 1000, "negative stop votes; 0 = never off"),
    "stop.consecutive_votes": between(1, 100, "votes"),
    # AORI
    "aori.w_c": between(0, 1, "weight"),
    "aori.w_d": between(0, 1, "weight"),
    "aori.grid": between(0.01, 5, "metres per cell; 0 would make every AORI 0"),
    "aori.explore_threshold": between(1, 1000, "visits"),
    "aori.density_eta": between(0, 10, "density normaliser"),
    "aori.map_size_m": between(1, 10_000, "metres"),
    "aori.pixel_stride": between(1, 64, "pixels"),
    "aori.max_depth": positive(100.0, "metres"),
    "aori.position_grid": between(0.01, 5, "metres per cell"),
    "aori.position_radius": between(0, 50, "metres"),
    # discrete step conversion
    "steps.forward_step": positive(10.0, "metres per forward step"),
    "steps.delta_theta_deg": positive(180.0, "degrees per turn step"),
    # VLM
    "vlm.backend": OneOf(("standin", "oracle", "gemini", "openai")),
    "vlm.model": AnyText("the backend's model name; empty for its default"),
    "vlm.temperature": between(0, 2, "sampling temperature"),
    "vlm.top_p": positive(1.0, "nucleus sampling"),
    "vlm.max_output_tokens": between(1, 1_000_000, "tokens"),
    "vlm.timeout_s": positive(3600.0, "seconds per request"),
    "vlm.max_retries": between(0, 100, "retries"),
    "vlm.retry_initial_s": between(0, 600, "seconds"),
    "vlm.budget_calls": between(0, 1_000_000_000, "calls per episode, 0 = unlimited"),
    "vlm.budget_tokens": between(0, 1e12, "tokens per episode, 0 = unlimited"),
    "vlm.budget_cost": between(0, 1e9, "cost per episode, 0 = unlimited"),
    "vlm.price_in_per_mtok": between(0, 1e6, "per million input tokens"),
    "vlm.price_out_per_mtok": between(0, 1e6, "per million output tokens"),
    "vlm.requests_per_minute": between(0, 1_000_000, "live requests per minute across the run, 0 = no cap"),
    "vlm.standin.profile": OneOf(("perfect", "noisy", "custom")),
    "vlm.standin.recall_scale_px": between(0, 1e7, "pixels; 0 = every instance is seen"),
    "vlm.standin.confusion_rate": between(0, 1, "probability per seen instance"),
    "vlm.standin.false_stop_rate": between(0, 1, "probability per negative stop vote"),
    "vlm.standin.wrong_arrow_rate": between(0, 1, "probability per Exec answer"),
    "vlm.standin.malformed_rate": between(0, 1, "probability per answer"),
    # GOAT lifelong episodes
    "goat.subgoals": between(1, 10, "subgoals per GOAT episode"),
    "goat.max_steps_per_subgoal": between(1, 10_000, "steps"),
    "goat.max_steps": between(1, 100_000, "steps per GOAT episode"),
    # ablations
    "ablation.dorsal_stream": BOOL,
    "ablation.ventral_stream": BOOL,
    "ablation.code_vlm": BOOL,
    "ablation.nav_ensurance": BOOL,
}


@functools.cache
def _field_names(kind: type) -> tuple[str, ...]:
    """What ``dataclasses.fields`` names for an instance of ``kind``, once per class (every
    config built, a log's stored one included, is walked)."""
    return tuple(f.name for f in dataclasses.fields(kind))


@functools.cache
def _is_section(kind: type) -> bool:
    """``dataclasses.is_dataclass`` of an instance of ``kind`` (not itself a class)."""
    return dataclasses.is_dataclass(kind)


def field_values(cfg: DataclassInstance) -> dict[str, Any]:
    """Every field of ``cfg`` by dotted name (the top-level ``preset`` too)."""
    out: dict[str, Any] = {}

    # The classes are typed ``type``: mypy checks a ``type[X]`` against the caches' Hashable
    # by X's unbound ``__hash__`` and rejects it.
    def walk(obj: object, prefix: str) -> None:
        kind: type = type(obj)
        for name in _field_names(kind):
            value: object = getattr(obj, name)
            value_kind: type = type(value)
            if (dataclasses.is_dataclass(value) if isinstance(value, type)
                    else _is_section(value_kind)):
                walk(value, f"{prefix}{name}.")  # nested sections: vlm.standin.*
            else:
                out[f"{prefix}{name}"] = value

    walk(cfg, "")
    return out


def problems(cfg: DataclassInstance) -> list[str]:
    """Every field of ``cfg`` outside its documented range (empty when all hold)."""
    out = []
    for key, value in field_values(cfg).items():
        rule = RANGES.get(key)
        if rule is not None and not rule.holds(value):
            why = f" ({rule.why})" if rule.why else ""
            out.append(f"{key}={value!r} is outside its range: {rule.describe()}{why}")
    return out


def check(cfg: DataclassInstance) -> None:
    """Raise :class:`ConfigError` (exit 2) naming the first field outside its range."""
    found = problems(cfg)
    if found:
        more = f" (and {len(found) - 1} more)" if len(found) > 1 else ""
        raise ConfigError(f"{found[0]}{more}; see docs/config-ranges.md")


def markdown() -> str:
    """The table as ``docs/config-ranges.md``."""
    lines = ["# Configuration ranges", "",
             "Every configuration field and the values it accepts, checked whenever a config "
             "is built (presets, stored configs, `--set`); a value outside its range is a usage "
             "error (exit 2) naming the field and the range. Written by "
             "`python -m doraemon_replay.config.ranges` from `doraemon_replay/config/ranges.py`.",
             "", "| field | range | meaning |", "|---|---|---|"]
    for key, rule in RANGES.items():
        lines.append(f"| `{key}` | {rule.describe()} | {rule.why} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":  # pragma: no cover - regenerates the docs page
    sys.stdout.write(markdown())
