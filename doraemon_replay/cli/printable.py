"""Text for a terminal or a CI log: no control character of a name reaches it raw.

A file name may hold a newline, a carriage return or an escape sequence. Printed raw,
``x\\n::warning file=x::pwn.mcap`` starts a line that GitHub Actions reads as a
workflow command, and an escape sequence rewrites the terminal. :func:`shown` escapes
such characters the way ``repr`` does (``\\n``, ``\\x1b``); the CLI's error lines pass
through it whole, and the CLI's standard streams (:class:`EscapingStream`) escape every
control character but the newlines of the text's own layout.
"""

from __future__ import annotations

import re
from typing import Any

# C0 and C1 controls, DEL, the Unicode line and paragraph separators, and the lone
# surrogates that stand for a name's undecodable bytes (which would not even encode).
_CONTROL = re.compile("[\x00-\x1f\x7f-\x9f\u2028\u2029\ud800-\udfff]")
_LAYOUT_KEPT = re.compile("[\x00-\x09\x0b-\x1f\x7f-\x9f\u2028\u2029\ud800-\udfff]")
_NAMED = {"\n": "\\n", "\r": "\\r", "\t": "\\t"}


def _escape(match: re.Match[str]) -> str:
    ch = match.group()
    return _NAMED.get(ch) or (f"\\x{ord(ch):02x}" if ord(ch) < 0x100 else f"\\u{ord(ch):04x}")


def shown(value: object) -> str:
    """``str(value)`` on one line with every control character escaped: for names (and
    whole one-line messages) in what the CLI prints."""
    return _CONTROL.sub(_escape, str(value))


class EscapingStream:
    """A text stream that escapes the control characters of whatever is written to it but
    newlines; a carriage return opening a write (a progress bar redrawing its line) passes
    too."""

    def __init__(self, stream: Any) -> None:
        self._stream = stream

    def write(self, text: str) -> int:
        head = "\r" if text.startswith("\r") else ""
        self._stream.write(head + _LAYOUT_KEPT.sub(_escape, text[len(head):]))
        return len(text)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)
