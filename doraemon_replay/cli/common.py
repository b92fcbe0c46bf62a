"""Flags spelled the same in every verb, and the parser that reports errors in one line."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from typing import Any, NoReturn

from doraemon_replay.cli.printable import shown
from doraemon_replay.config import Config, apply_overrides, preset
from doraemon_replay.errors import EXIT_USAGE, UsageError


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line on standard error and exit code 2."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(shown(f"{self.prog}: error: {message} (see '{self.prog} --help')") + "\n")
        raise SystemExit(EXIT_USAGE)


def non_negative_int(text: str) -> int:
    try:
        value = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}")
    return value


def seed_int(text: str) -> int:
    """A seed or an index: a non-negative integer below 2**63 (logs and tables hold int64)."""
    value = non_negative_int(text)
    if value >= 2**63:
        raise argparse.ArgumentTypeError(f"expected an integer below 2**63, got {text!r}")
    return value


def positive_int(text: str) -> int:
    value = non_negative_int(text)
    if value == 0:
        raise argparse.ArgumentTypeError("expected a positive integer, got 0")
    return value


def finite_float(text: str, *, low: float | None = None, high: float | None = None,
                 low_open: bool = False) -> float:
    """A finite float within [low, high] (``low_open``: above low); NaN and infinities are
    refused, as is a number that overflows to one (``1e309``)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    if low is not None and (value <= low if low_open else value < low):
        raise argparse.ArgumentTypeError(
            f"expected a number {'above' if low_open else 'of at least'} {low:g}, got {text!r}")
    if high is not None and value > high:
        raise argparse.ArgumentTypeError(f"expected a number of at most {high:g}, got {text!r}")
    return value


def float_in(low: float | None = None, high: float | None = None, *,
             low_open: bool = False) -> Callable[[str], float]:
    """An argparse type: :func:`finite_float` within the given range."""
    def parse(text: str) -> float:
        return finite_float(text, low=low, high=high, low_open=low_open)

    parse.__name__ = "number"  # what argparse names in "invalid number value"
    return parse


def ray_address(text: str) -> str:
    """``--ray-address``: ``auto``, ``HOST:PORT`` or ``ray://HOST:PORT`` (a port 1-65535)."""
    host, _, port = text.removeprefix("ray://").rpartition(":")
    bare = host[1:-1] if host.startswith("[") and host.endswith("]") else host  # [IPv6]
    if text == "auto":
        return text
    if (not bare or (":" in bare and bare == host) or any(c.isspace() for c in bare)
            or not port.isdigit() or not 0 < int(port) < 65536):
        raise argparse.ArgumentTypeError(f"expected auto, HOST:PORT or ray://HOST:PORT, got "
                                         f"{text!r}")
    return text


def add_config_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default="paper", choices=["paper", "authors_code"],
                   help="parameter preset (default: paper)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. --set retrieval.top_k=12 (repeatable)")


def add_house_flags(p: argparse.ArgumentParser, *, default_seed: int | None = 0) -> None:
    p.add_argument("--house-seed", type=seed_int, default=default_seed, metavar="S",
                   help=f"seed of the generated house (default: {default_seed})")
    p.add_argument("--mjcf", default=None, metavar="FILE",
                   help="use your own MJCF scene instead of a generated house")
    p.add_argument("--targets", default=None, metavar="JSON",
                   help="with --mjcf: JSON naming the target objects")


def add_debug_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument("--debug", action="store_true", help="show tracebacks on errors")


def config_from(args: argparse.Namespace) -> Config:
    """The preset with ``--set`` overrides; ``--vlm`` (when the verb has it) becomes
    ``vlm.backend``, so a log's config names the backend that answered."""
    overrides = list(args.overrides)
    vlm = vlm_name(args)
    if vlm is not None:
        overrides.insert(0, f"vlm.backend={vlm}")
    return apply_overrides(preset(args.preset), overrides)


_NOTICED: set[str] = set()


def vlm_name(args: argparse.Namespace) -> str | None:
    """``--vlm`` with old names mapped (``oracle`` -> ``standin``, said once on stderr)."""
    from doraemon_replay.vlm.backends import OLD_NAMES

    name = getattr(args, "vlm", None)
    if name in OLD_NAMES:
        if name not in _NOTICED:
            _NOTICED.add(name)
            sys.stderr.write(f"note: --vlm {name} is the old name of --vlm {OLD_NAMES[name]} "
                             "(the stand-in, profile from vlm.standin.profile, default perfect)\n")
        name = OLD_NAMES[name]
        args.vlm = name
    return name


def add_vlm_flags(p: argparse.ArgumentParser, *, default_cache: str,
                  cache_choices: tuple[str, ...] = ("record", "replay", "fallback", "off"),
                  default_vlm: str | None = "standin") -> None:
    """``--vlm``, ``--vlm-model``, ``--vlm-base-url`` and ``--vlm-cache``; keys come from the
    environment only (GEMINI_API_KEY / GOOGLE_API_KEY, OPENAI_API_KEY), never from flags."""
    p.add_argument("--vlm", default=default_vlm, choices=["standin", "oracle", "gemini", "openai"],
                   help="the VLM backend (default: %(default)s; standin is the offline stand-in, "
                        "profile by --set vlm.standin.profile=perfect|noisy; oracle is its old "
                        "name)")
    p.add_argument("--vlm-model", default=None, metavar="NAME", help="model name for the backend")
    p.add_argument("--vlm-base-url", default=None, metavar="URL",
                   help="endpoint (proxies, self-hosted servers, tests)")
    p.add_argument("--vlm-cache", default=default_cache, choices=list(cache_choices),
                   help=f"response cache mode (default: {default_cache})")


def distinct_paths(paths: list[str]) -> list[str]:
    """Each file once (by resolved path), saying so on standard error when one was given more
    than once (a log is one episode, however often it is named)."""
    from pathlib import Path

    first: dict[str, str] = {}
    seen: dict[str, int] = {}
    for p in paths:
        key = str(Path(p).resolve())
        seen[key] = seen.get(key, 0) + 1
        first.setdefault(key, p)
    for key, n in seen.items():
        if n > 1:
            print(f"note: {shown(first[key])} was given {n} times; it is one episode and counted once",
                  file=sys.stderr)
    return list(first.values())
def add_executor_flags(p: argparse.ArgumentParser) -> None:
    """``--executor {local,ray}``, ``--ray-address`` and ``--ray-files``; ``--workers`` then
    defaults to 1 locally and to the cluster's CPUs under Ray."""
    p.add_argument("--executor", default="local", choices=["local", "ray"],
                   help="where the tasks run: this machine's processes, or a Ray cluster "
                        "(the [ray] extra; default: local)")
    p.add_argument("--ray-address", default=None, metavar="HOST:PORT", type=ray_address,
                   help="with --executor ray: the address `ray start --head` printed, or "
                        "ray://HOST:10001 (default: $RAY_ADDRESS, else a Ray on 127.0.0.1 for the run)")
    p.add_argument("--ray-files", default="auto", choices=["auto", "shared", "driver"],
                   help="with --executor ray: workers see the driver's paths (shared), or the "
                        "log bytes travel through the driver (driver); default: detect per task")
    p.set_defaults(workers=None)


def executor_from(args: argparse.Namespace, *, files: Callable[[Any], Any] | None = None,
                  requests_per_minute: int = 0) -> Any:
    """The executor the flags of :func:`add_executor_flags` name; ``files`` says which files
    an item reads and where it writes (see :class:`doraemon_replay.runtime.executor_ray.Files`)."""
    from doraemon_replay.runtime.executor import make_executor
    from doraemon_replay.runtime.pacing import Paced

    if getattr(args, "executor", "local") == "ray":
        from doraemon_replay.runtime.executor_ray import RayExecutor, import_ray

        import_ray()  # a usage error with the install line, before any work starts
        return RayExecutor(workers=args.workers, address=args.ray_address,
                           file_mode=args.ray_files, files=files,
                           requests_per_minute=requests_per_minute)
    if getattr(args, "ray_address", None):
        raise UsageError("--ray-address needs --executor ray")
    local = make_executor(args.workers or 1)
    return Paced(local, requests_per_minute) if requests_per_minute > 0 else local


def reads_first(job: tuple[Any, ...]) -> Any:
    """The files of a job whose first element is the one log it reads (``files=`` of
    :func:`executor_from` for replay, whatif, eval and sweep)."""
    from doraemon_replay.runtime.executor_ray import Files

    return Files(reads=(job[0],))
