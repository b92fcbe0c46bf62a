"""Entry point of the ``doraemon`` console script.

Exit codes (the README's table): 0 ok; 1 a check found a difference or
damage; 2 usage error; 3 input error; 4 external service error; 130
interrupted; 70 an internal error (a bug: rerun with --debug and report it).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import sys
import traceback
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from doraemon_replay import __version__
from doraemon_replay.cli.printable import EscapingStream, shown
from doraemon_replay.errors import EXIT_INTERRUPTED, DoraemonError
from doraemon_replay.runtime import interrupts

if TYPE_CHECKING:
    from doraemon_replay.cli.common import OneLineParser

EXIT_INTERNAL = 70

# verb -> module under doraemon_replay.cli; each has add_arguments(parser) and run(args) -> int.
VERBS: dict[str, str] = {
    "demo": "demo",
    "sim": "sim",
    "record": "record",
    "doctor": "doctor",
    "cache": "cache",
    "replay": "replay",
    "whatif": "whatif",
    "agent-pass": "agent_pass",
    "resim": "resim",
    "sweep": "sweep",
    "eval": "eval",
    "view": "view",
    "import-ros2": "import_ros2",
    "golden": "golden",
    "report": "report",
}


def build_parser() -> OneLineParser:
    from doraemon_replay.cli.common import OneLineParser

    parser = OneLineParser(prog="doraemon", description="Record, replay, evaluate and view "
                           "DORAEMON navigation episodes.")
    parser.add_argument("--version", action="version", version=f"doraemon-replay {__version__}")
    sub = parser.add_subparsers(dest="verb", metavar="VERB", parser_class=OneLineParser)
    for verb, module_name in VERBS.items():
        module = importlib.import_module(f"doraemon_replay.cli.{module_name}")
        doc = (module.__doc__ or "").strip().splitlines()
        p = sub.add_parser(verb, help=doc[0] if doc else verb, description=module.__doc__,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    # Before the verbs' imports (the first second of a run): an early Ctrl-C or SIGTERM is 130.
    previous = interrupts.install()
    try:
        interrupts.deliver_held()  # one that came while the CLI's own modules were imported
        return _main(argv)
    except KeyboardInterrupt:  # while the parser is built, or once the verb has returned
        print("doraemon: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        interrupts.restore(previous)


def _main(argv: Sequence[str] | None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "verb", None):
        parser.print_help(sys.stderr)
        return 2
    debug = bool(getattr(args, "debug", False))
    stdout, stderr = sys.stdout, sys.stderr
    safe = PipeSafe(EscapingStream(stdout))
    sys.stdout, sys.stderr = safe, EscapingStream(stderr)
    try:
        return _run(args, debug)
    finally:
        safe.flush()  # while a closed pipe is still caught here, not at interpreter exit
        sys.stdout, sys.stderr = stdout, stderr


class PipeSafe:
    """Standard output that a closed pipe (``doraemon doctor ... | head -1``) cannot break:
    once the reader is gone, output is dropped and the verb finishes with its own exit code."""

    def __init__(self, stream: Any) -> None:
        self._stream = stream
        self.closed_pipe = False

    def write(self, text: str) -> int:
        if not self.closed_pipe:
            try:
                return int(self._stream.write(text) or 0)
            except BrokenPipeError:
                self._gone()
        return len(text)

    def flush(self) -> None:
        if not self.closed_pipe:
            try:
                self._stream.flush()
            except BrokenPipeError:
                self._gone()

    def _gone(self) -> None:
        self.closed_pipe = True
        with contextlib.suppress(OSError, ValueError, AttributeError):
            # Point the descriptor at /dev/null so the interpreter's last flush succeeds too.
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, self._stream.fileno())
            os.close(devnull)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def _run(args: argparse.Namespace, debug: bool) -> int:
    try:
        return int(args._run(args) or 0)
    except DoraemonError as exc:
        if debug:
            traceback.print_exc()
        _say(f"doraemon {args.verb}: error: {exc}")
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"doraemon {args.verb}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:  # a bug: one line, unless --debug
        if interrupts.is_interrupt(exc):  # a Ctrl-C that a wrapper (ctypes) got hold of
            print(f"doraemon {args.verb}: interrupted", file=sys.stderr)
            return EXIT_INTERRUPTED
        if debug:
            traceback.print_exc()
        _say(f"doraemon {args.verb}: internal error: {type(exc).__name__}: {exc} "
             "(rerun with --debug for the traceback)")
        return EXIT_INTERNAL


def _say(line: str) -> None:
    """An error line as the README promises it: one line, whatever names or text a library
    put in it (control characters escaped), and no API key (belt and braces: the clients
    redact their own messages)."""
    from doraemon_replay.vlm.secrets import environment_secrets, redact

    print(shown(redact(line, *environment_secrets())), file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
