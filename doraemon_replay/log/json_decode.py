"""Decoding a log's JSON records: ``json.loads``'s values, by ``orjson`` where it gives them.

A step record is 5 KB of numbers; ``orjson`` decodes it twice as fast as the standard
library, and the other records three to four times (measured on recorded logs). Its
values are the standard library's on everything it accepts, but for one case: an integer
beyond 64 bits, which it reads as a float. A record holding an integer token of 19 or
more digits therefore goes to ``json.loads``, as does one that may nest deeper than the
stack lets ``json.loads`` go (it raises RecursionError; ``orjson`` decodes 1024 levels)
and anything ``orjson`` refuses (NaN, Infinity, a lone surrogate, an out-of-range float,
text that is not UTF-8), so every record decodes to the same value, or fails with the
same error, as it did before.
"""

from __future__ import annotations

import json
import sys
from types import FrameType
from typing import Any

try:
    import orjson
except ImportError:  # pragma: no cover - a dependency; the standard library alone is slower
    orjson = None  # type: ignore[assignment]

# Each byte's class: a digit is "0", the bytes that continue a number's fraction or
# exponent are ".", an opening bracket "[", anything else " ". An integer token of 19
# digits or more then shows as " " or "[" followed by 19 "0"s (or starts the text); a
# fraction's digits follow a ".".
_CLASSES = bytes(48 if 48 <= b <= 57 else 46 if b in b".eE" else 91 if b in b"[{" else 32
                 for b in range(256))
# ``json.loads`` raises RecursionError for nesting deeper than the stack has room for,
# which ``orjson`` decodes (to 1024 levels): a text that may nest that deep (as many
# opening brackets, in strings or not) goes to ``json.loads``. The frames ``json.loads``
# itself adds, and a few more.
_JSON_FRAMES = 12
# Fewer opening brackets than this never reach the limit (the stack is not walked for
# them: a step record has about a hundred); a caller within this many frames of the
# recursion limit is past where ``json.loads`` itself can be relied on.
_SHALLOW = 256


def _nesting_room() -> int:
    """How deep ``json.loads`` can nest here before the recursion limit (a lower bound)."""
    frame: FrameType | None = sys._getframe(1)
    depth = 0
    while frame is not None:
        depth += 1
        frame = frame.f_back
    return sys.getrecursionlimit() - depth - _JSON_FRAMES


_RUN = b"0" * 19
_LONG_INTEGER = b" " + _RUN
_LONG_AFTER_BRACKET = b"[" + _RUN  # a list's first item: "[" is a class of its own


def loads(data: bytes | memoryview) -> Any:
    """``json.loads(data)``: the same value, or the same exception."""
    if orjson is not None:
        raw = data if type(data) is bytes else bytes(data)
        classes = raw.translate(_CLASSES)
        opens = classes.count(b"[")
        if (_LONG_INTEGER not in classes and _LONG_AFTER_BRACKET not in classes
                and not classes.startswith(_RUN)
                and (opens < _SHALLOW or opens < _nesting_room())):
            try:
                return orjson.loads(raw)
            except orjson.JSONDecodeError:
                pass  # what orjson refuses, json.loads decides (a value or its own error)
    if (type(data) is memoryview and data.ndim == 1 and data.itemsize == 1
            and data.c_contiguous and len(data) > 1 and data[0] == 0x7B and data[1]):
        # A record read from a chunk is a view of it, which ``json.loads`` does not take:
        # decoded here exactly as it decodes bytes that start so (UTF-8).
        return json.loads(str(data, "utf-8", "surrogatepass"))
    return json.loads(data if type(data) is bytes else bytes(data))
