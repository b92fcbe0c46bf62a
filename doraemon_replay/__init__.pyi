# The types of the names doraemon_replay/__init__.py loads on first use (its __getattr__).
from doraemon_replay.api import differences as differences
from doraemon_replay.api import evaluate as evaluate
from doraemon_replay.api import log_paths as log_paths
from doraemon_replay.api import notebook_viewer_available as notebook_viewer_available
from doraemon_replay.api import open_log as open_log
from doraemon_replay.api import open_logs as open_logs
from doraemon_replay.api import replay_log as replay_log
from doraemon_replay.api import subgoals as subgoals
from doraemon_replay.api import summarise as summarise
from doraemon_replay.api import view as view
from doraemon_replay.api import whatif as whatif
from doraemon_replay.config import Config as Config
from doraemon_replay.errors import DoraemonError as DoraemonError
from doraemon_replay.log.reader import EpisodeLog as EpisodeLog
from doraemon_replay.log.records import EpisodeRecord as EpisodeRecord
from doraemon_replay.log.records import StepRecord as StepRecord
from doraemon_replay.log.records import SubgoalRecord as SubgoalRecord
from doraemon_replay.log.records import VlmRecord as VlmRecord
from doraemon_replay.replay.strict import Divergence as Divergence
from doraemon_replay.replay.strict import ReplayReport as ReplayReport
from doraemon_replay.types import Observation as Observation

__version__: str
__all__: list[str]
