"""The DORAEMON agent: ``Agent.step(observation, task) -> Decision``.

One step: (1) the stop check votes; two consecutive positive votes stop;
(2) the proposer draws candidates (shortened in precision mode); (3) the
dorsal stream adds a memory node on its schedule (caption -> embedding),
rebuilds the hierarchy on its step schedule and retrieves what is relevant;
(4) Nav-Ensurance scores the recent path and, when stuck, escapes instead of
asking; (5) otherwise Exec-VLM chooses an arrow, and an answer that names none
becomes a recorded fallback. The agent never touches the simulator: the
optional detector label table (segmentation id -> category) only turns each
frame into the perception that requests carry for the stand-in VLM.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from doraemon_replay.agent.annotate import annotate, label_positions
from doraemon_replay.agent.decision import Decision
from doraemon_replay.agent.ensurance import StuckDetector, choose_escape
from doraemon_replay.agent.exploration import ExplorationMap
from doraemon_replay.agent.hierarchy import Hierarchy, HierarchyCache, build_hierarchy
from doraemon_replay.agent.memory import MemoryNode, TopologicalMap, caption_keywords
from doraemon_replay.agent.proposer import ActionProposer, Candidate
from doraemon_replay.agent.retrieval import Query, RetrievalResult, retrieve
from doraemon_replay.config import Config
from doraemon_replay.errors import InputError
from doraemon_replay.numeric import compiled, fixedmath
from doraemon_replay.types import Action, Observation, Pose, Task
from doraemon_replay.vlm.cache import CachedVlm
from doraemon_replay.vlm.embedders import TextEmbedder, first_words
from doraemon_replay.vlm.keys import FRAME_HASHES
from doraemon_replay.vlm.knowledge import KnowledgeGraph, category_graph, graph_from_answer
from doraemon_replay.vlm.parsing import parse_action, parse_done, parse_json_object
from doraemon_replay.vlm.perception import perceive, with_arrows
from doraemon_replay.vlm.prompts import (
    caption_prompt,
    decompose_prompt,
    exec_prompt,
    num,
    plain_exec_prompt,
    stop_prompt,
)
from doraemon_replay.vlm.record import VlmRecord
from doraemon_replay.vlm.types import GenerationConfig, VlmRequest

POSE_JUMP_SLACK_M = 0.25
BLOCKED_FRACTION = 0.25  # a move that walked less than this share of r was blocked


class AgentError(InputError):
    """The agent was given something it cannot work with (an empty task, a bad frame)."""


class Agent:
    def __init__(self, config: Config, vlm: CachedVlm, embedder: TextEmbedder | None, *,
                 model: str, labels: Mapping[int, str] | None = None) -> None:
        """``labels`` names the segmentation's ids (a detector's classes) so requests carry
        each image's perception; without it (or on frames without segmentation) they carry
        none."""
        self.config = config
        self.vlm = vlm
        self.embedder = embedder
        self.model = model
        self.labels = dict(labels) if labels is not None else None
        if config.ablation.dorsal_stream and embedder is None:
            raise AgentError("the dorsal stream needs an embedder (or turn it off with "
                             "--set ablation.dorsal_stream=false)")
        self.generation = GenerationConfig(config.vlm.temperature, config.vlm.top_p,
                                           config.vlm.max_output_tokens)
        self._outer_sink = vlm.sink
        vlm.sink = self._collect
        self._records: list[VlmRecord] = []
        self.task: Task | None = None

    # -- episode lifecycle ---------------------------------------------------------------
    def reset(self, task: Task, *, seed: int, goal_image: np.ndarray | None = None,
              goal_perception: dict[str, Any] | None = None) -> None:
        """A new episode: everything starts afresh. ``goal_image`` (a GOAT image goal) is shown
        to the VLM beside each frame, with its perception when the agent has a label table."""
        self.rng = np.random.default_rng(seed)
        self.vlm.new_episode()
        self.topo = TopologicalMap(self.config.memory)
        self.hierarchy: Hierarchy | None = None
        self._hierarchy_cache = HierarchyCache()  # what the next rebuild can reuse
        self.proposer: ActionProposer | None = None
        self.last_pose: Pose | None = None
        self.last_action: Action | None = None
        self.blocked: list[tuple[float, float, float]] = []  # x, y, world heading
        self.n_steps = 0
        self._seen_step: int | None = None
        self._seen: dict[str, Any] | None = None
        self.subgoal = -1
        self.next_subgoal(task, goal_image=goal_image, goal_perception=goal_perception)

    def next_subgoal(self, task: Task, *, goal_image: np.ndarray | None = None,
                     goal_perception: dict[str, Any] | None = None) -> None:
        """GOAT: the next subgoal of a lifelong episode, from where the agent stands. The
        topological map, the hierarchy and the exploration map persist; the stop votes,
        precision mode, the stuck window, the retrieval query and the knowledge graph (CoDe
        decomposes the new instruction at the next step) start afresh."""
        if not isinstance(task.category, str) or not task.text.strip():
            raise AgentError("the task is empty: name a target category or an instruction")
        self.task = task
        self.subgoal += 1
        self.goal_image = goal_image
        self.goal_perception = goal_perception
        self.stuck = StuckDetector(self.config.stuck)
        self.votes: list[int] = []
        self.precision: dict[str, Any] = {"active": False, "trigger": None}
        self._negatives = 0  # consecutive negative stop votes while precision mode is on
        self.graph: KnowledgeGraph | None = None
        self.query_embedding: np.ndarray | None = None

    def _collect(self, record: VlmRecord) -> None:
        self._records.append(record)
        if self._outer_sink is not None:
            self._outer_sink(record)

    def _perception(self, obs: Observation) -> dict[str, Any] | None:
        """What a detector sees in this frame (computed once per frame)."""
        if self.labels is None or obs.segmentation is None:
            return None
        if self._seen_step != obs.step:
            self._seen_step = obs.step
            self._seen = perceive(obs.rgb, obs.depth, obs.segmentation, self.labels)
        return self._seen

    def _ask(self, role: str, prompt: str, obs: Observation, images: tuple[np.ndarray, ...],
             perception: tuple[dict[str, Any] | None, ...] | None = None) -> str:
        if perception is None and self.labels is not None:
            perception = tuple(self._perception(obs) for _ in images)
        request = VlmRequest(role=role, model=self.model, prompt=prompt, images=images,  # type: ignore[arg-type]
                             generation=self.generation, perception=perception, step=obs.step)
        return self.vlm.generate(request).text

    # -- the step ------------------------------------------------------------------------
    def step(self, obs: Observation, task: Task) -> Decision:
        if self.task is None or task != self.task:
            raise AgentError("call reset(task, seed=...) with this task before step()")
        cfg = self.config
        self._records = []
        flags: list[str] = []
        obs = self._sanitize(obs, flags)
        decision = Decision(step=obs.step, t_ns=obs.t_ns, pose=obs.pose.to_dict(),
                            action=Action.stop(), chosen=None, candidates=[])
        if self.proposer is None or self.graph is None:
            self._start(obs, decision)
        assert self.proposer is not None and self.graph is not None
        self._check_motion(obs.pose, flags)

        vote = self._stop_vote(obs, task)
        self.votes.append(vote)
        decision.stop_vote = vote
        decision.stop_votes = list(self.votes)
        need = cfg.stop.consecutive_votes
        if len(self.votes) >= need and all(v == 1 for v in self.votes[-need:]):
            decision.stop_reason = "stop_votes"
            return self._finish(decision, obs, Action.stop(), None, flags)
        if vote == 1 and cfg.ablation.nav_ensurance and not self.precision["active"] \
                and cfg.precision.trigger in ("first_vote", "either"):
            self._precision_on("first_vote", obs.step, decision)
        elif self.precision["active"]:
            self._negatives = self._negatives + 1 if vote == 0 else 0
            off = cfg.precision.off_after_negative_votes
            if off and self._negatives >= off:
                self.precision = {"active": False, "trigger": None, "off_step": obs.step,
                                  "off_reason": f"{self._negatives} negative stop votes"}
                decision.precision_event = "off"

        scale = cfg.precision.gamma_step if self.precision["active"] else 1.0
        cands, cloud = self.proposer.propose(obs, scale=scale, min_step=cfg.precision.min_step,
                                             blocked=tuple(h for _, _, h in self.blocked))
        if cloud.valid_pixels and len(cloud.floor) == 0:
            flags.append("no_navigable_pixels")
        decision.candidates = [c.to_dict() for c in cands]

        memory_lines: list[str] = []
        node_added = False
        if cfg.ablation.dorsal_stream:
            node_added = self._remember(obs, decision)
            result = self._retrieve(obs)
            if result is not None:
                decision.retrieval = result.to_dict()
                memory_lines = self._memory_text(result, obs)

        if cfg.ablation.nav_ensurance:
            state = self.stuck.update(obs.pose, node_added=node_added)
            decision.stuck = state.to_dict()
            if state.flag:
                esc = choose_escape(cands, self.proposer.thetas, self.proposer.last_r_free,
                                    obs.pose, self.stuck.xy, self.rng, cfg.escape)
                self.stuck.restart()
                decision.escape = esc.to_dict()
                decision.stuck["escape"] = esc.kind
                return self._finish(decision, obs, esc.action, None, flags)

        chosen, visible = self._exec(obs, task, cands, memory_lines, decision)
        if visible and cfg.ablation.nav_ensurance and not self.precision["active"] \
                and cfg.precision.trigger in ("exec_visible", "either"):
            self._precision_on("exec_visible", obs.step, decision)
        return self._finish(decision, obs, _to_action(chosen), chosen, flags)

    def _precision_on(self, trigger: str, step: int, decision: Decision) -> None:
        self.precision = {"active": True, "trigger": trigger, "step": step}
        self._negatives = 0
        decision.precision_event = "on"

    def perceive(self, obs: Observation, task: Task) -> Decision:
        """The open-loop agent pass over someone else's run (a robot's): the dorsal stream
        (captions, embeddings, map, hierarchy, retrieval for the task) and the stuck detector,
        no stop check, no proposer and no action."""
        if self.task is None or task != self.task:
            raise AgentError("call reset(task, seed=...) with this task before perceive()")
        self._records = []
        flags: list[str] = []
        obs = self._sanitize(obs, flags)
        decision = Decision(step=obs.step, t_ns=obs.t_ns, pose=obs.pose.to_dict(), action=None,
                            chosen=None, candidates=[])
        if self.proposer is None or self.graph is None:
            self._start(obs, decision)
        node_added = False
        if self.config.ablation.dorsal_stream:
            node_added = self._remember(obs, decision)
            result = self._retrieve(obs)
            if result is not None:
                decision.retrieval = result.to_dict()
        state = self.stuck.update(obs.pose, node_added=node_added)
        decision.stuck = state.to_dict()
        decision.flags = flags
        decision.vlm = list(self._records)
        self.last_pose = obs.pose
        return decision

    # -- parts ---------------------------------------------------------------------------
    def _start(self, obs: Observation, decision: Decision) -> None:
        cfg = self.config
        assert self.task is not None
        if self.proposer is None:
            self.proposer = ActionProposer(cfg.proposer, cfg.sim, ExplorationMap(
                (obs.pose.x, obs.pose.y), resolution=cfg.proposer.exploration_resolution,
                thickness_m=cfg.proposer.ray_thickness, threshold=cfg.proposer.explore_threshold))
        if cfg.ablation.ventral_stream and cfg.ablation.code_vlm:
            goal = self._goal_images()
            answer = self._ask("decompose", decompose_prompt(self.task.text), obs, goal[0],
                               goal[1][1:] if goal[1] is not None else None)
            self.graph = graph_from_answer(answer, self.task.category)
        else:
            self.graph = category_graph(self.task.category, ("CoDe-VLM is switched off",))
        decision.graph = self.graph.to_dict()
        if cfg.ablation.dorsal_stream and self.embedder is not None:
            # An image goal's words say nothing of the object: the query is what CoDe-VLM
            # read from the goal image.
            text = self.task.text
            if self.goal_image is not None:
                text = self.graph.description or self.graph.target
            self.query_embedding = self.embedder.embed(text)
            decision.query = {"text": text,
                              "embedding": self.query_embedding.tolist()}

    def _goal_images(self, frame: dict[str, Any] | None = None
                     ) -> tuple[tuple[np.ndarray, ...], tuple[dict[str, Any] | None, ...] | None]:
        """The goal image to add after a request's own images, and the perception tuple
        (``frame`` first) when the agent has a label table."""
        if self.goal_image is None:
            return (), ((frame,) if self.labels is not None else None)
        if self.labels is None:
            return (self.goal_image,), None
        return (self.goal_image,), (frame, self.goal_perception)

    def _sanitize(self, obs: Observation, flags: list[str]) -> Observation:
        depth = np.asarray(obs.depth, dtype=np.float32)
        if depth.ndim != 2 or obs.rgb.ndim != 3 or obs.rgb.shape[:2] != depth.shape:
            raise AgentError(f"frame {obs.step}: rgb {obs.rgb.shape} and depth {depth.shape} "
                             "do not match")
        hi = _clean_depth_max(depth)
        if hi is None:
            # min/max are NaN, infinite or negative exactly when some pixel is: two
            # reductions before the masks.
            lo, hi = (float(depth.min()), float(depth.max())) if depth.size else (0.0, 0.0)
        else:
            lo = 0.0
        bad = None if math.isfinite(lo) and math.isfinite(hi) and lo >= 0 else \
            ~np.isfinite(depth) | (depth < 0)
        if bad is not None and np.any(bad):
            flags.append("bad_depth")
            depth = np.where(bad, np.float32(0.0), depth)
        if not (hi > 0 if bad is None else np.any(depth > 0)):
            flags.append("empty_depth")
        if not all(math.isfinite(v) for v in (obs.pose.x, obs.pose.y, obs.pose.z, obs.pose.yaw)):
            raise AgentError(f"frame {obs.step}: the pose is not finite ({obs.pose})")
        return dataclasses.replace(obs, depth=depth) if depth is not obs.depth else obs

    def _check_motion(self, pose: Pose, flags: list[str]) -> None:
        """Flag pose jumps; remember headings the body could not move along."""
        self.blocked = [b for b in self.blocked if math.hypot(pose.x - b[0], pose.y - b[1]) < 0.1]
        if self.last_pose is None or self.last_action is None:
            return
        moved = math.hypot(pose.x - self.last_pose.x, pose.y - self.last_pose.y)
        if moved > self.last_action.r + POSE_JUMP_SLACK_M:
            flags.append("pose_jump")
            self.stuck.restart()
            self.blocked = []
        elif self.last_action.r > 0.05 and moved < BLOCKED_FRACTION * self.last_action.r:
            flags.append("blocked")
            self.blocked.append((pose.x, pose.y, self.last_pose.yaw + self.last_action.theta))

    def _stop_vote(self, obs: Observation, task: Task) -> int:
        if self.goal_image is None:
            answer = self._ask("stop", stop_prompt(task.text), obs, (obs.rgb,))
        else:
            extra, per = self._goal_images(self._perception(obs))
            answer = self._ask("stop", stop_prompt(task.text), obs, (obs.rgb, *extra), per)
        return parse_done(answer).value or 0

    def _remember(self, obs: Observation, decision: Decision) -> bool:
        cfg = self.config.memory
        if not self.topo.should_add(obs.step, obs.pose.x, obs.pose.y):
            return False
        assert self.embedder is not None and self.query_embedding is not None
        caption = self._ask("caption", caption_prompt(), obs, (obs.rgb,)).strip()
        text = first_words(caption, cfg.caption_words) or "nothing"
        emb = self.embedder.embed(text)
        o_t = (1.0 + fixedmath.dot(emb, self.query_embedding)) / 2.0
        node = self.topo.add(MemoryNode(
            id=len(self.topo), step=obs.step, t_s=obs.t_ns / 1e9, x=obs.pose.x, y=obs.pose.y,
            yaw=obs.pose.yaw, caption=caption, keywords=caption_keywords(caption),
            embedding=emb, target_likelihood=o_t))
        decision.memory_added = {**node.to_dict(), "embedded_text": text}
        due = (self.hierarchy is None
               or obs.step - self.hierarchy.built_at_step >= cfg.rebuild_interval)
        if due:
            self.hierarchy = build_hierarchy(self.topo.nodes, cfg, step=obs.step,
                                             cache=self._hierarchy_cache)
            decision.rebuild = self.hierarchy.to_dict()
        return True

    def _retrieve(self, obs: Observation) -> RetrievalResult | None:
        if not len(self.topo) or self.query_embedding is None or self.graph is None:
            return None
        q = Query(self.query_embedding, self.graph.keywords(), obs.pose.x, obs.pose.y,
                  obs.t_ns / 1e9, obs.step)
        return retrieve(self.hierarchy, self.topo.nodes, q, self.config.retrieval)

    def _memory_text(self, result: RetrievalResult, obs: Observation) -> list[str]:
        lines: list[str] = []
        if result.failed:
            return lines
        nodes = self.topo.nodes
        by_id: dict[str, MemoryNode] | None = None
        for s in result.ranked[: self.config.retrieval.top_k]:
            i = int(s.id[3:]) if s.id.startswith("L3:") and s.id[3:].isdecimal() else -1
            if 0 <= i < len(nodes) and f"L3:{nodes[i].id}" == s.id:  # an id is its place
                n: MemoryNode | None = nodes[i]
            else:  # ids the map numbered otherwise: look them all up
                if by_id is None:
                    by_id = {f"L3:{m.id}": m for m in nodes}
                n = by_id.get(s.id)
            if n is None:
                continue
            d = math.hypot(n.x - obs.pose.x, n.y - obs.pose.y)
            # Bearing of the node's place relative to the current heading (left positive).
            bearing = (math.degrees(math.atan2(n.y - obs.pose.y, n.x - obs.pose.x) - obs.pose.yaw)
                       + 180.0) % 360.0 - 180.0 if d > 1e-6 else 0.0
            lines.append(f"{first_words(n.caption, 20)} ({num(d, 1)} m away, bearing "
                         f"{num(bearing, 0)} deg, {obs.step - n.step} steps ago, "
                         f"relevance {num(s.score)})")
        return lines

    def _exec(self, obs: Observation, task: Task, cands: list[Candidate], memory: list[str],
              decision: Decision) -> tuple[Candidate, bool]:
        cfg = self.config
        image = annotate(obs.rgb, cands)
        FRAME_HASHES.derived(image, obs.rgb)  # its key hashes only the rows drawn on
        cand_dicts = decision.candidates  # the dicts of ``cands``, made once in step()
        if cfg.ablation.ventral_stream:
            assert self.graph is not None
            prompt = exec_prompt(task.text, cand_dicts, memory, self.graph.summary(),
                                 precision=bool(self.precision["active"]),
                                 stuck=bool(decision.stuck and (decision.stuck.get("score") or 0)
                                            >= cfg.stuck.score_threshold))
        else:
            prompt = plain_exec_prompt(task.text, cand_dicts)
        frame = None
        if self.labels is not None:
            frame = with_arrows(self._perception(obs), label_positions(cands, image.shape))
        extra, perception = self._goal_images(frame)
        answer = self._ask("exec", prompt, obs, (image, *extra), perception)
        parsed = parse_action(answer, [c.id for c in cands])
        obj, _ = parse_json_object(answer)
        visible = bool(obj is not None and obj.get("target_visible") is True)
        if parsed.value is None:
            choice = _fallback(cands)
            decision.fallback = {"reason": parsed.reason, "chosen": choice.id}
            return choice, visible
        return next(c for c in cands if c.id == parsed.value), visible

    def _finish(self, decision: Decision, obs: Observation, action: Action,
                chosen: Candidate | None, flags: list[str]) -> Decision:
        decision.action = action
        decision.chosen = chosen.id if chosen is not None else None
        decision.precision = dict(self.precision)
        decision.flags = flags
        decision.vlm = list(self._records)
        if self.proposer is not None:
            self.proposer.note_action(obs.step, chosen)
        self.last_pose = obs.pose
        self.last_action = action
        self.n_steps += 1
        return decision


_FLOAT32_INF_BITS = 0x7F800000  # +inf; every finite float32 with its sign bit clear is below


def _clean_depth_max(depth: np.ndarray) -> float | None:
    """``float(depth.max())`` of a float32 depth image whose every pixel is finite and not
    negative (not -0.0 either), in one integer reduction; None for any other image.

    The bits of a float32 with its sign bit clear, read as an unsigned integer, order as
    the floats do, and only NaN and +inf reach the bits of +inf; a set sign bit reads
    above them all.
    """
    if depth.dtype != np.float32 or not depth.size:
        return None
    kern = compiled.kernels()
    if kern is not None and depth.flags.c_contiguous and depth.flags.aligned:
        bits = kern.float_bits_max(depth)  # the same maximum, in one vectorised pass
        if bits >= _FLOAT32_INF_BITS:
            return None
        return float(np.uint32(bits).view(np.float32))
    top = depth.view(np.uint32).max()
    if int(top) >= _FLOAT32_INF_BITS:
        return None
    return float(top.view(np.float32))


def _fallback(cands: list[Candidate]) -> Candidate:
    """The proposer's own preference: the longest unexplored arrow, else any move, else 0."""
    arrows = [c for c in cands if c.kind == "arrow"]
    if arrows:
        return sorted(arrows, key=lambda c: (c.explored, -c.r, abs(c.theta), c.id))[0]
    rotations = [c for c in cands if c.kind == "rotate"]
    return rotations[0] if rotations else cands[0]


def _to_action(c: Candidate) -> Action:
    if c.kind == "turn_around":
        return Action.turn_around()
    return Action.move(c.r, c.theta)
