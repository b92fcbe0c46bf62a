"""The task model of the recorder: a job, a task kind and what a recorded episode came to.

ObjectNav and GOAT are two kinds of one task (as habitat-lab's task with its
measures, or Gymnasium's env under its wrappers): a :class:`TaskKind` makes
the job's episode, names its log, names the recorder that writes it and runs
the episode with that recorder observing, returning a :class:`RecordSummary`.
Everything around it (the claim of the log, the stale partial, the
abandoned writer of a failed run, the executor, the CLI's lines) is one path
for every kind (:func:`recorders.sim_record.record_episode`), so a new task
kind is one module with one such object, registered in
:data:`recorders.sim_record.TASK_KINDS`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, TypeVar

if TYPE_CHECKING:
    from doraemon_replay.agent.core import Agent
    from doraemon_replay.config import Config
    from doraemon_replay.sim.env import NavEnv
    from doraemon_replay.world.navworld import NavWorld
    from recorders.mcap_recorder import McapRecorder


@dataclass(frozen=True)
class RecordJob:
    """One episode to record: the episode (house, index, task kind), where its log goes, the
    agent's config and the VLM and embedder that serve it. Plain data, so it runs the same in
    this process or in a worker."""

    house_seed: int
    index: int
    out_dir: str
    config: dict[str, Any]
    vlm: str = "standin"
    vlm_model: str | None = None
    vlm_base_url: str | None = None
    cache_mode: str = "record"
    embedder: str = "minilm"
    overwrite: bool = False
    timing: bool = False
    task: str = "objectnav"  # a key of recorders.sim_record.TASK_KINDS
    subgoals: int | None = None  # GOAT: subgoals per episode (None: goat.subgoals)


@dataclass(frozen=True)
class SubgoalSummary:
    """One subgoal of a recorded lifelong episode."""

    index: int
    kind: str
    goal: str
    success: bool
    spl: float | None
    steps: int
    outcome: str


@dataclass(frozen=True)
class RecordSummary:
    """What one recorded episode came to, whatever its task kind: the same fields for every
    kind, a subgoal row each for a lifelong one (its ``success_rate`` and mean ``spl``)."""

    task_kind: str
    house_seed: int | None
    index: int
    path: str
    target: str | None  # the ObjectNav category; None for a sequence of goals
    success: bool
    spl: float | None
    steps: int
    path_length: float
    stop_reason: str
    success_rate: float | None = None  # over the subgoals, for a lifelong episode
    subgoals: tuple[SubgoalSummary, ...] = ()

    def lines(self, note: str = "") -> list[str]:
        """The episode's line (``note`` at its end), then one line per subgoal."""
        if self.success_rate is None:
            return [f"house {self.house_seed} episode {self.index:>3} {self.target or '-':<11} "
                    f"success={self.success!s:<5} spl={_spl(self.spl)} steps={self.steps:>2} "
                    f"{self.stop_reason:<10} -> {self.path}{note}"]
        # spl as the ObjectNav line and the subgoal lines write it (a mean SPL of 0.44, not
        # "44.2%"), so that the head and its rows read alike.
        won = sum(s.success for s in self.subgoals)
        head = (f"house {self.house_seed} {self.task_kind.upper()} episode {self.index:>3}: "
                f"SR {100 * self.success_rate:.0f}% ({won}/{len(self.subgoals)}) "
                f"spl={_spl(self.spl)} steps={self.steps:>2} {self.stop_reason:<10} "
                f"-> {self.path}{note}")
        return [head, *(f"  subgoal {s.index} {s.kind:<8} {s.goal[:40]:<40} "
                        f"success={s.success!s:<5} spl={_spl(s.spl)} steps={s.steps:>3} "
                        f"{s.outcome}" for s in self.subgoals)]


@dataclass(frozen=True)
class Skipped:
    """A job not recorded: its log exists, or another live run is recording it."""

    index: int
    reason: str


def _spl(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


E = TypeVar("E")


class TaskKind(Protocol[E]):
    """One kind of task: its episodes (of type ``E``), their log names, the recorder that
    writes them, and the run of one episode."""

    name: str

    @property
    def recorder(self) -> type[McapRecorder]:
        """The observer class that writes this kind's logs."""
        ...

    def episode(self, world: NavWorld, job: RecordJob, config: Config) -> E:
        """The job's episode in ``world``."""
        ...

    def log_name(self, episode: E, config: Config) -> str:
        """The log's file name in the job's folder."""
        ...

    def run(self, env: NavEnv, agent: Agent, episode: E, recorder: McapRecorder) -> RecordSummary:
        """Run ``episode`` to its end with ``recorder`` observing; what it came to."""
        ...
