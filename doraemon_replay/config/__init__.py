"""One nested configuration of dataclasses, two presets, dotted overrides.

Every parameter of ``SPEC.md`` is named once here. ``paper`` (the default)
holds the paper's values; ``authors_code`` holds the values of the authors'
public code where the two disagree. Where the paper gives no number (the stuck
window ``T``, ``k`` and ``S_th``), the ``paper`` preset uses ours and says so
in the field's comment.

Overrides use dotted keys, ``retrieval.top_k=12``; an unknown key is refused
with the nearest valid keys, a value of the wrong type with the expected type.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import hashlib
import json
import math
import types
import typing
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any, Literal

from doraemon_replay.config.ranges import check as check_ranges
from doraemon_replay.errors import ConfigError


@dataclass(frozen=True)
class SimConfig:
    """The simulated body, its camera and its clock."""

    width: int = 640
    height: int = 360
    hfov_deg: float = 131.0
    camera_height: float = 1.5
    camera_pitch: float = -0.45  # radians, negative looks down
    agent_radius: float = 0.17
    agent_height: float = 1.5
    linear_speed: float = 0.5  # m/s, for the sim clock
    angular_speed: float = 1.0  # rad/s, for the sim clock
    decision_time: float = 0.5  # s added to every step
    max_steps: int = 40
    slide: bool = True  # slide along an obstacle instead of stopping at it
    shadows: bool = False
    grid_resolution: float = 0.05  # m, occupancy grid for geodesic distances
    probe_step: float = 0.02  # m between collision probes along a move
    clearance_margin: float = 0.01  # m kept between the body and any obstacle


@dataclass(frozen=True)
class SuccessConfig:
    """When an episode counts as a success (SPEC.md section 2, success distance)."""

    # "viewpoint": stop within `distance` geodesic of a goal viewpoint and the
    # object visible in the final frame (paper's visual check + code's viewpoints).
    # "object_distance": within `distance` of the object's footprint, object visible.
    mode: Literal["viewpoint", "object_distance"] = "viewpoint"
    distance: float = 0.3
    viewpoint_radius: float = 1.0  # m from the object's footprint
    min_visible_pixels: int = 50


@dataclass(frozen=True)
class ProposerConfig:
    """The VLMnav-style action proposer."""

    rotation_bins: int = 60
    fov_scale: float = 1.5  # candidate rays span +-fov_scale * hfov / 2
    min_action_dist: float = 0.5
    max_action_dist: float = 1.7
    clip_frac: float = 0.66  # eta: arrow length = min(clip_frac * r_free, max_action_dist)
    min_arrow_length: float = 0.75
    navigable_height_tol: float = 0.2  # |h - floor| below this is navigable
    turn_around_cooldown: int = 3
    explore_threshold: int = 3
    exploration_resolution: float = 0.01  # m per exploration-map cell (100 px/m)
    explored_frac: float = 0.8  # a ray is explored up to min(explored_frac * r, max_action_dist)
    ray_thickness: float = 0.6  # m (60 px at 100 px/m)
    min_arrow_spacing_deg: float = 20.0
    # An arrow's end keeps this distance (from the body's centre) to the nearest obstacle
    # seen along its ray: length = min(clip_frac * r_free, max_action_dist, d_obstacle - this).
    min_obstacle_clearance: float = 0.5
    # "free_distance" drops a ray whose free distance is <= min_arrow_length (the paper's
    # reading); "length" drops an arrow whose drawn length is <= it (the authors' code).
    short_arrow_rule: Literal["free_distance", "length"] = "free_distance"


@dataclass(frozen=True)
class MemoryConfig:
    """Topological map and the four-level hierarchy (dorsal stream)."""

    update_interval: int = 3  # S_update, steps
    sample_distance: float = 0.5  # m moved that also adds a node
    connect_distance: float = 1.0
    spatial_weight: float = 0.4  # combined distance = w*spatial + (1-w)*(1-cos)
    l2_threshold: float = 1.0
    adaptive_high_factor: float = 1.5  # threshold factor with more than adaptive_high_count obs
    adaptive_high_count: int = 20
    adaptive_low_factor: float = 0.8  # threshold factor with fewer than adaptive_low_count obs
    adaptive_low_count: int = 10
    room_cluster_distance: float = 3.0  # theta_2, m
    rebuild_interval: int = 5  # steps between hierarchy rebuilds (never wall clock)
    caption_words: int = 30


@dataclass(frozen=True)
class RetrievalConfig:
    """Top-down beam search over the hierarchy and its four-part score."""

    w_sem: float = 0.45
    w_spa: float = 0.30
    w_key: float = 0.20
    w_time: float = 0.05
    semantic_form: Literal["normalized", "cosine"] = "normalized"  # (1+cos)/2 or cos
    spatial_form: Literal["exp", "inverse"] = "exp"  # exp(-d/scale) or 1/(1+d)
    spatial_scale: float = 5.0
    time_form: Literal["exp", "inverse_steps"] = "exp"  # exp(-dt/scale) or 1/(1+rate*steps)
    time_scale: float = 600.0
    time_rate: float = 0.1
    beam_width: int = 5
    top_k: int = 8
    failure_threshold: float = 0.4


@dataclass(frozen=True)
class StuckConfig:
    """Nav-Ensurance stuck detection.

    The paper names eta, rho and area gain but gives no window, no ``k`` and no
    score threshold: the ``paper`` preset's ``window = 10`` steps, ``consecutive
    = 3`` windows and ``score_threshold = 6.0`` are this project's choice. The
    point values are the authors' code's.
    """

    rule: Literal["consecutive", "rolling_mean"] = "consecutive"
    unit: Literal["steps", "memory_nodes"] = "steps"
    window: int = 10
    consecutive: int = 3
    rolling_windows: int = 5
    score_threshold: float = 6.0
    eta_threshold: float = 0.25
    eta_points: float = 4.0
    area_gain_threshold: float = 0.35  # m^2
    area_points: float = 3.0
    area_cell: float = 0.25  # m, grid cell for the area covered by the window's path
    rho_threshold: float = 2.0  # rad/m
    rho_path_max: float = 0.5  # m; rho only counts on a path shorter than this
    rho_points: float = 3.0


@dataclass(frozen=True)
class EscapeConfig:
    """Context-aware escape moves."""

    corner_turn: float = math.pi * 0.75
    backward_step: float = 0.3
    random_turn_max: float = math.pi / 2
    sidestep: float = 0.5


@dataclass(frozen=True)
class PrecisionConfig:
    """Adaptive precision navigation near the target."""

    gamma_step: float = 0.1
    min_step: float = 0.0  # the code keeps at least 0.2 m
    # "first_vote" (the code's rule, and "near the target" in the paper's words) is the
    # default: "exec_visible" also fires on a target seen from afar, and moves of
    # gamma_step * 1.7 m then crawl toward it for the rest of the episode.
    trigger: Literal["first_vote", "exec_visible", "either"] = "first_vote"
    # Precision mode switches off after this many consecutive negative stop votes
    # (0 keeps it on for the rest of the episode once triggered).
    off_after_negative_votes: int = 3


@dataclass(frozen=True)
class StopConfig:
    consecutive_votes: int = 2


@dataclass(frozen=True)
class AoriConfig:
    """AORI, both variants (SPEC.md section 4.3)."""

    w_c: float = 0.8
    w_d: float = 0.2
    grid: float = 0.1  # paper variant, m
    explore_threshold: int = 3
    density_eta: float = 0.8
    map_size_m: float = 50.0  # the paper's 5000 px map at 100 px/m
    pixel_stride: int = 4
    max_depth: float = 5.0
    position_grid: float = 0.2
    position_radius: float = 0.6


@dataclass(frozen=True)
class StepConversionConfig:
    forward_step: float = 0.25
    delta_theta_deg: float = 30.0  # 25 reproduces the paper's worked table


@dataclass(frozen=True)
class StandinConfig:
    """The offline stand-in VLM and its seeded error model (``vlm.standin.*``).

    ``profile`` names a set of the knobs below: ``perfect`` (no errors) or ``noisy``.
    Setting ``vlm.standin.profile`` sets every knob to that profile's values; a knob set
    after it makes the profile ``custom`` (its model string then carries a digest of the
    knobs). The ``noisy`` rates are this project's assumptions about a real VLM, not
    measurements of any model.
    """

    profile: Literal["perfect", "noisy", "custom"] = "perfect"
    # Detection recall by pixel area: an instance of ``a`` pixels is seen with probability
    # 1 - exp(-a / recall_scale_px); 0 means every instance is seen.
    recall_scale_px: float = 0.0
    confusion_rate: float = 0.0  # a seen instance is named as a similar category
    false_stop_rate: float = 0.0  # a negative stop vote turns positive
    wrong_arrow_rate: float = 0.0  # the chosen arrow is replaced by another one
    malformed_rate: float = 0.0  # the answer's format is broken (the parser falls back)


STANDIN_PROFILES: dict[str, dict[str, float]] = {
    "perfect": {"recall_scale_px": 0.0, "confusion_rate": 0.0, "false_stop_rate": 0.0,
                "wrong_arrow_rate": 0.0, "malformed_rate": 0.0},
    # Assumed rates (not measured on any model): small objects are often missed (half
    # of the instances of ~140 px, nearly all above 1 500 px are seen), one in ten seen
    # objects is named as a look-alike, a few premature stop votes, a wrong arrow one time
    # in ten and a broken answer one time in twenty.
    "noisy": {"recall_scale_px": 200.0, "confusion_rate": 0.1, "false_stop_rate": 0.05,
              "wrong_arrow_rate": 0.1, "malformed_rate": 0.05},
}


@dataclass(frozen=True)
class VlmConfig:
    # "oracle" is the old name of "standin" (logs recorded before keep it).
    backend: Literal["standin", "oracle", "gemini", "openai"] = "standin"
    model: str = ""
    temperature: float = 1.0
    top_p: float = 0.8
    max_output_tokens: int = 1024
    timeout_s: float = 60.0
    max_retries: int = 4
    retry_initial_s: float = 1.0  # first backoff delay; doubles with jitter
    budget_calls: int = 0  # per episode, 0 = unlimited
    budget_tokens: int = 0
    budget_cost: float = 0.0  # per episode, in the currency of the prices below
    price_in_per_mtok: float = 0.0  # cost estimate per million input tokens
    price_out_per_mtok: float = 0.0
    standin: StandinConfig = field(default_factory=StandinConfig)
    requests_per_minute: int = 0  # live requests across the whole run (all workers), 0 = no cap


@dataclass(frozen=True)
class GoatConfig:
    """GOAT lifelong episodes: how many subgoals, and the step budgets per subgoal and per
    episode (a subgoal that spends its budget fails and the next starts where the agent is)."""

    subgoals: int = 6
    max_steps_per_subgoal: int = 40
    max_steps: int = 240


@dataclass(frozen=True)
class AblationConfig:
    """The paper's ablation switches."""

    dorsal_stream: bool = True
    ventral_stream: bool = True
    code_vlm: bool = True
    nav_ensurance: bool = True


@dataclass(frozen=True)
class Config:
    """The whole configuration: one instance describes a run completely."""

    preset: str = "paper"
    sim: SimConfig = field(default_factory=SimConfig)
    success: SuccessConfig = field(default_factory=SuccessConfig)
    proposer: ProposerConfig = field(default_factory=ProposerConfig)
    memory: MemoryConfig = field(default_factory=MemoryConfig)
    retrieval: RetrievalConfig = field(default_factory=RetrievalConfig)
    stuck: StuckConfig = field(default_factory=StuckConfig)
    escape: EscapeConfig = field(default_factory=EscapeConfig)
    precision: PrecisionConfig = field(default_factory=PrecisionConfig)
    stop: StopConfig = field(default_factory=StopConfig)
    aori: AoriConfig = field(default_factory=AoriConfig)
    steps: StepConversionConfig = field(default_factory=StepConversionConfig)
    vlm: VlmConfig = field(default_factory=VlmConfig)
    ablation: AblationConfig = field(default_factory=AblationConfig)
    goat: GoatConfig = field(default_factory=GoatConfig)

    def __post_init__(self) -> None:
        # Every way of building a config (preset, stored config, --set) passes here.
        check_ranges(self)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        """Canonical JSON: sorted keys, floats in their shortest round-trip form."""
        return json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))

    def hash(self) -> str:
        """A short stable digest of the configuration (the ``config_hash`` column)."""
        return hashlib.sha256(self.to_json().encode()).hexdigest()[:12]

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Config:
        """Rebuild a config from :meth:`to_dict` output; unknown keys are refused."""
        config: Config = _from_dict(cls, data, prefix="")
        return config


PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "authors_code": {
        "memory.update_interval": 3,
        "retrieval.w_sem": 0.35,
        "retrieval.w_spa": 0.30,
        "retrieval.w_key": 0.20,
        "retrieval.w_time": 0.15,
        "retrieval.semantic_form": "cosine",
        "retrieval.spatial_form": "inverse",
        "retrieval.time_form": "inverse_steps",
        "retrieval.beam_width": 3,
        "stuck.rule": "rolling_mean",
        "stuck.unit": "memory_nodes",
        "precision.min_step": 0.2,
        "proposer.min_obstacle_clearance": 0.6,
        "proposer.short_arrow_rule": "length",
        "aori.grid": 0.2,
    },
}


def preset(name: str = "paper") -> Config:
    """The named preset (``paper`` or ``authors_code``)."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    cfg = Config(preset=name)
    return _apply_pairs(cfg, PRESETS[name].items())


def all_keys(cfg: Config | None = None) -> list[str]:
    """Every dotted key that an override can set (nested sections such as
    ``vlm.standin.profile`` included)."""
    cfg = cfg or Config()
    keys: list[str] = []

    def walk(obj: Any, prefix: str) -> None:
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if dataclasses.is_dataclass(value):
                walk(value, f"{prefix}{f.name}.")
            elif prefix:
                keys.append(f"{prefix}{f.name}")

    walk(cfg, "")
    return keys


# The sections that only measure: the success rule, AORI, the stuck scores and the step
# conversion. `doraemon eval --set` changes them over existing logs (no re-recording); the
# agent's own keys change what it does, a question for `doraemon whatif`.
METRIC_SECTIONS: tuple[str, ...] = ("success", "aori", "stuck", "steps")


def metric_keys() -> list[str]:
    """The keys ``doraemon eval --set`` takes (:data:`METRIC_SECTIONS`)."""
    return [k for k in all_keys() if k.split(".")[0] in METRIC_SECTIONS]


def metric_overrides(cfg: Config, overrides: Iterable[str]) -> Config:
    """:func:`apply_overrides` of metric keys only: ``cfg`` with the measures' settings
    changed, validated like every ``--set``; any other key is refused by name."""
    overrides = list(overrides)
    for item in overrides:
        key = item.partition("=")[0].strip()
        if key.split(".")[0] not in METRIC_SECTIONS and key in all_keys(cfg):
            raise ConfigError(
                f"--set {key}: eval changes only the metric keys ("
                + ", ".join(f"{s}.*" for s in METRIC_SECTIONS)
                + "); a change of what the agent does needs `doraemon whatif --set`")
    return apply_overrides(cfg, overrides)


def get_value(cfg: Config, key: str) -> Any:
    """The value of a dotted key."""
    obj: Any = cfg
    for part in key.split("."):
        obj = getattr(obj, part)
    return obj


def apply_overrides(cfg: Config, overrides: Iterable[str]) -> Config:
    """Apply ``key=value`` strings such as ``retrieval.top_k=12`` to a config."""
    pairs: list[tuple[str, Any]] = []
    for item in overrides:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"override {item!r} is not KEY=VALUE (for example retrieval.top_k=12)")
        pairs.append((key.strip(), raw.strip()))
    return _apply_pairs(cfg, pairs)


def _apply_pairs(cfg: Config, pairs: Iterable[tuple[str, Any]]) -> Config:
    valid = all_keys(cfg)
    for key, raw in pairs:
        if key not in valid:
            near = difflib.get_close_matches(key, valid, n=3, cutoff=0.5)
            sections_list = ", ".join(f.name for f in dataclasses.fields(cfg) if f.name != "preset")
            hint = f"; did you mean {', '.join(near)}?" if near else f"; sections: {sections_list}"
            raise ConfigError(f"unknown config key {key!r}{hint}")
        *path, name = key.split(".")
        holder: Any = cfg
        for part in path:
            holder = getattr(holder, part)
        value = _coerce(key, raw, typing.get_type_hints(type(holder))[name])
        changes: dict[str, Any] = {name: value}
        if key == "vlm.standin.profile":
            changes.update(STANDIN_PROFILES.get(value, {}))
        elif path == ["vlm", "standin"] and getattr(holder, name) != value:
            changes["profile"] = "custom"
        cfg = _replace_at(cfg, path, changes)
    return cfg


def _replace_at(obj: Any, path: list[str], changes: dict[str, Any]) -> Any:
    if not path:
        return dataclasses.replace(obj, **changes)
    head = path[0]
    return dataclasses.replace(obj, **{head: _replace_at(getattr(obj, head), path[1:], changes)})


def standin_label(cfg: VlmConfig) -> str:
    """The stand-in's profile as tables show it: ``perfect``, ``noisy`` or ``custom-<digest>``
    (a profile whose knobs were changed after it was named)."""
    s = cfg.standin
    knobs = {k: getattr(s, k) for k in STANDIN_PROFILES["perfect"]}
    if s.profile != "custom" and STANDIN_PROFILES.get(s.profile) == knobs:
        return s.profile
    digest = hashlib.sha256(json.dumps(knobs, sort_keys=True).encode()).hexdigest()[:8]
    return f"custom-{digest}"


_PLAIN_INT = 1 << 64  # an int whose ``str`` cannot fail (past 4300 digits it raises)


def _coerce(key: str, raw: Any, hint: Any) -> Any:
    """Convert an override's value to the field's declared type, or refuse it."""
    kind = type(raw)
    if kind is hint and (kind is str or kind is bool or (kind is float and math.isfinite(raw))
                         or (kind is int and -_PLAIN_INT < raw < _PLAIN_INT)):
        return raw  # a stored value of its own type: what the conversions below return it as
    origin = typing.get_origin(hint)
    if origin is Literal:
        choices = typing.get_args(hint)
        if raw in choices:
            return raw
        raise ConfigError(f"{key} must be one of {', '.join(map(str, choices))}, got {raw!r}")
    if origin in (types.UnionType, typing.Union):
        raise ConfigError(f"{key} cannot be overridden")  # no such fields yet; keep explicit
    text = str(raw)
    try:
        if hint is bool:
            if isinstance(raw, bool):
                return raw
            lowered = text.lower()
            if lowered in ("true", "1", "yes", "on"):
                return True
            if lowered in ("false", "0", "no", "off"):
                return False
            raise ValueError(text)
        if hint is int:
            if isinstance(raw, bool):
                raise ValueError(text)
            if isinstance(raw, int):
                return raw
            return int(text, 10)
        if hint is float:
            if isinstance(raw, bool):
                raise ValueError(text)
            value = float(raw) if isinstance(raw, int | float) else float(text)
            if not math.isfinite(value):
                raise ValueError(text)
            return value
        if hint is str:
            return text
    except ValueError:
        name = getattr(hint, "__name__", str(hint))
        raise ConfigError(f"{key} expects a finite {name}, got {raw!r}") from None
    raise ConfigError(f"{key} has an unsupported type {hint!r}")


@functools.cache
def _type_hints(cls: type) -> dict[str, Any]:
    """A config class's resolved hints, once (resolving them costs milliseconds per log read)."""
    return typing.get_type_hints(cls)


@functools.cache
def _fields_of(cls: type) -> dict[str, tuple[Any, bool]]:
    """A config class's fields: each one's hint and whether it is a section (a dataclass),
    once (every stored config of every log read is rebuilt through them)."""
    hints = _type_hints(cls)
    return {f.name: (hints[f.name], dataclasses.is_dataclass(hints[f.name]))
            for f in dataclasses.fields(cls)}


def _from_dict(cls: type, data: dict[str, Any], prefix: str) -> Any:
    fields_ = _fields_of(cls)
    unknown = sorted(set(data) - fields_.keys())
    if unknown:
        raise ConfigError(f"unknown config key {prefix}{unknown[0]!r} in a stored config")
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        hint, section = fields_[name]
        if section:
            kwargs[name] = _from_dict(hint, value, prefix=f"{prefix}{name}.")
        else:
            kwargs[name] = _coerce(f"{prefix}{name}", value, hint)
    return cls(**kwargs)
