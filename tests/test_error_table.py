"""The README's exit-code table is the CLI's: every code it lists exists and every error's code
is listed."""

from __future__ import annotations

import re
from pathlib import Path

from doraemon_replay import errors
from doraemon_replay.cli.main import EXIT_INTERNAL

README = Path(__file__).resolve().parents[1] / "README.md"


def _subclasses(cls: type) -> list[type]:
    out = []
    for sub in cls.__subclasses__():
        out += [sub, *_subclasses(sub)]
    return out


def test_the_readme_table_lists_exactly_the_cli_codes():
    text = README.read_text()
    table = text[text.index("### Exit codes"):]
    table = table[: table.index("\n\n", table.index("| code |"))]
    listed = {int(m) for m in re.findall(r"^\| (\d+) \|", table, flags=re.M)}
    codes = {errors.EXIT_OK, errors.EXIT_CHECK_FAILED, errors.EXIT_USAGE, errors.EXIT_INPUT,
             errors.EXIT_SERVICE, errors.EXIT_INTERRUPTED, EXIT_INTERNAL}
    assert listed == codes
    # Import the modules that define error classes, then check every one's code is listed.
    import doraemon_replay.files.outputs
    import doraemon_replay.log.validate
    import doraemon_replay.replay.session
    import doraemon_replay.vlm.cache  # noqa: F401

    for cls in _subclasses(errors.DoraemonError):
        assert cls.exit_code in listed, cls
