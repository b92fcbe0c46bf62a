"""The response cache: the heart of deterministic replay.

Every answered request becomes one typed :class:`~doraemon_replay.vlm.record.VlmRecord`
(the ``/doraemon/vlm`` record of a log: step, role, model, key, prompt, answer, tokens,
latency, source), built once, here (:meth:`CachedVlm._emit`).
The cache *is* that stream of records: :class:`CachedVlm` hands each record
to a sink as soon as it is answered, so a crash loses nothing answered, and
a cache is rebuilt from the records of one or many logs.

Modes: ``record`` (ask the backend, keep the answer), ``replay`` (answer from
the cache; a miss raises :class:`CacheMiss`), ``fallback`` (a miss asks the
backend), ``off`` (always ask the backend, never read the cache).
"""

from __future__ import annotations

import dataclasses
import difflib
import json
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, cast, get_args

import msgspec

from doraemon_replay.config import VlmConfig
from doraemon_replay.errors import CheckFailed, InputError, ServiceError, UsageError
from doraemon_replay.files.inputs import open_input
from doraemon_replay.vlm.keys import base_payload, key_from_payload
from doraemon_replay.vlm.record import Injected, TokenCounts, VlmRecord, worded
from doraemon_replay.vlm.types import Source, VlmBackend, VlmRequest, VlmResponse

CacheMode = Literal["record", "replay", "fallback", "off"]
CACHE_MODES: tuple[str, ...] = ("record", "replay", "fallback", "off")
CACHE_FILE_FORMAT = "doraemon-vlm-cache"
CACHE_FILE_VERSION = 1
SOURCES: tuple[str, ...] = get_args(Source)


class CacheMiss(CheckFailed):
    """Replay asked for an answer the cache does not hold (exit 1: the code asks something new)."""

    def __init__(self, request: VlmRequest, key: str, nearest: VlmRecord | None) -> None:
        where = f"step {request.step}" if request.step is not None else "outside a step"
        msg = f"VLM cache miss at {where}, role {request.role}, key {key[:16]}"
        if nearest is None:
            msg += ": the cache holds no answer for this role"
        else:
            diff = list(difflib.unified_diff(
                nearest.prompt.splitlines(), request.prompt.splitlines(),
                fromfile=f"cached (step {nearest.step})", tofile="requested",
                lineterm="", n=1))
            shown = [line for line in diff[2:] if line.startswith(("-", "+", "@"))][:8]
            msg += ("; nearest cached prompt differs: " + " | ".join(shown) if shown
                    else "; the nearest cached prompt is identical, so images, model, "
                    "generation config or call order differ")
        msg += " (use --vlm-cache fallback with --vlm to answer misses from a backend)"
        super().__init__(msg)
        self.request = request
        self.key = key
        self.nearest = nearest


class BudgetExhausted(ServiceError):
    """The episode's VLM budget (calls, tokens or cost) is spent; the episode stops cleanly."""


@dataclass
class Budget:
    """Per-episode limits on live calls; 0 means unlimited."""

    max_calls: int = 0
    max_tokens: int = 0
    max_cost: float = 0.0
    price_in_per_mtok: float = 0.0
    price_out_per_mtok: float = 0.0
    calls: int = 0
    tokens: int = 0
    cost: float = 0.0

    @classmethod
    def from_config(cls, v: VlmConfig) -> Budget:
        return cls(v.budget_calls, v.budget_tokens, v.budget_cost, v.price_in_per_mtok,
                   v.price_out_per_mtok)

    def fresh(self) -> Budget:
        """The same limits with nothing spent (a new episode)."""
        return dataclasses.replace(self, calls=0, tokens=0, cost=0.0)

    def check(self) -> None:
        if self.max_calls and self.calls >= self.max_calls:
            raise BudgetExhausted(f"VLM budget spent: {self.calls} of {self.max_calls} calls")
        if self.max_tokens and self.tokens >= self.max_tokens:
            raise BudgetExhausted(f"VLM budget spent: {self.tokens} of {self.max_tokens} tokens")
        if self.max_cost and self.cost >= self.max_cost:
            raise BudgetExhausted(f"VLM budget spent: cost estimate {self.cost:.4f} of "
                                  f"{self.max_cost:.4f}")

    def charge(self, response: VlmResponse) -> None:
        self.calls += 1
        self.tokens += response.input_tokens + response.output_tokens
        self.cost += (response.input_tokens * self.price_in_per_mtok
                      + response.output_tokens * self.price_out_per_mtok) / 1e6


class ResponseCache:
    """Records by key, in the order they were added."""

    def __init__(self, records: Iterable[VlmRecord] = ()) -> None:
        self._by_key: dict[str, VlmRecord] = {}
        self._order: list[str] = []
        for r in records:
            self.add(r)

    def __len__(self) -> int:
        return len(self._order)

    def add(self, record: VlmRecord) -> None:
        key = record.key
        if key not in self._by_key:
            self._order.append(key)
        self._by_key[key] = record

    def get(self, key: str) -> VlmRecord | None:
        return self._by_key.get(key)

    def records(self) -> list[VlmRecord]:
        return [self._by_key[k] for k in self._order]

    def nearest(self, request: VlmRequest) -> VlmRecord | None:
        """The cached record of the same role whose prompt is most similar."""
        same = [r for r in self.records() if r.role == request.role]
        if not same:
            return None
        return max(same, key=lambda r: (difflib.SequenceMatcher(
            None, r.prompt, request.prompt, autojunk=False).ratio(), -same.index(r)))

    def save(self, path: Path) -> None:
        """Write a cache file (JSON lines: a header, then one record per line, its JSON as a
        log holds it with the keys sorted)."""
        with Path(path).open("w", encoding="utf-8") as fh:
            fh.write(json.dumps({"format": CACHE_FILE_FORMAT, "version": CACHE_FILE_VERSION})
                     + "\n")
            for r in self.records():
                fh.write(json.dumps(r.to_json(), sort_keys=True, ensure_ascii=False) + "\n")

    @classmethod
    def load(cls, path: Path) -> ResponseCache:
        try:
            with open_input(path) as fh:  # a FIFO or a device is refused, never waited on
                lines = fh.read().decode("utf-8").splitlines()
            header = json.loads(lines[0]) if lines else {}
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InputError(f"{path}: not a VLM cache file ({exc})") from None
        if header.get("format") != CACHE_FILE_FORMAT:
            raise InputError(f"{path}: not a VLM cache file (no {CACHE_FILE_FORMAT} header)")
        if int(header.get("version", 0)) > CACHE_FILE_VERSION:
            raise InputError(f"{path}: cache file version {header['version']} is newer than "
                             f"this toolkit reads ({CACHE_FILE_VERSION}); upgrade doraemon-replay")
        try:  # each line checked as a log's /doraemon/vlm record is
            return cls(VlmRecord.from_json(json.loads(line)) for line in lines[1:]
                       if line.strip())
        except (json.JSONDecodeError, RecursionError) as exc:
            raise InputError(f"{path}: damaged cache record ({exc})") from None
        except msgspec.ValidationError as exc:
            raise InputError(f"{path}: damaged cache record ({worded(exc)})") from None


class CachedVlm:
    """A backend behind the cache, with ordinals, budget and a record sink.

    ``sink`` receives each answered request's record as it happens (the log
    writer's ``/doraemon/vlm`` channel). Call :meth:`new_episode` between
    episodes: ordinals and the budget are per episode.
    """

    def __init__(self, backend: VlmBackend | None, cache: ResponseCache | None = None, *,
                 mode: CacheMode = "record", sink: Callable[[VlmRecord], None] | None = None,
                 budget: Budget | None = None) -> None:
        if mode not in CACHE_MODES:
            raise UsageError(f"unknown VLM cache mode {mode!r}; choose one of {CACHE_MODES}")
        if backend is None and mode != "replay":
            raise UsageError(f"VLM cache mode {mode!r} needs a backend (--vlm)")
        self.backend = backend
        self.cache = cache if cache is not None else ResponseCache()
        self.mode = mode
        self.sink = sink
        self.budget = budget or Budget()
        self._seen: Counter[str] = Counter()

    def new_episode(self) -> None:
        self._seen.clear()
        self.budget = self.budget.fresh()

    def generate(self, request: VlmRequest) -> VlmResponse:
        payload = base_payload(request)  # hashes each image once for key and record alike
        # The first key of a payload names it (its canonical JSON, hashed): identical
        # requests share it, and the first of them (most are) needs no second key.
        first = key_from_payload(payload, 0)
        ordinal = self._seen[first]
        self._seen[first] += 1
        key = first if ordinal == 0 else key_from_payload(payload, ordinal)
        if self.mode in ("replay", "fallback"):
            hit = self.cache.get(key)
            if hit is not None:
                response = VlmResponse(text=hit.answer, source="cache", model=hit.model,
                                       input_tokens=hit.tokens.input,
                                       output_tokens=hit.tokens.output, key=key,
                                       injected=tuple({"kind": e.kind, "detail": e.detail}
                                                      for e in hit.injected))
                # Who answered, not how this run fetched it: a re-recording from the cache
                # writes the record it read (older refreshed logs said "cache": their origin).
                # (an origin that names no source this version knows, which no toolkit
                # writes, counts as the record's source)
                origin = hit.origin if hit.origin in SOURCES else hit.source
                self._emit(request, response, key, ordinal, payload["images"],
                           cached_source=cast("Source", origin), cached_latency=hit.latency_ms)
                return response
            if self.mode == "replay":
                raise CacheMiss(request, key, self.cache.nearest(request))
        assert self.backend is not None
        if self.backend.source == "live":
            self.budget.check()
        response = self.backend.generate(dataclasses.replace(request, cache_key=key))
        if response.source == "live":
            self.budget.charge(response)
        response = VlmResponse(text=response.text, source=response.source, model=response.model,
                               input_tokens=response.input_tokens,
                               output_tokens=response.output_tokens,
                               latency_ms=response.latency_ms if response.source == "live" else None,
                               key=key, injected=response.injected)
        record = self._emit(request, response, key, ordinal, payload["images"])
        self.cache.add(record)
        return response

    def _emit(self, request: VlmRequest, response: VlmResponse, key: str, ordinal: int,
              image_hashes: list[str], *, cached_source: Source | None = None,
              cached_latency: float | None = None) -> VlmRecord:
        """The one place a VLM record is built: what was asked, and how it was answered."""
        source = cached_source or response.source
        record = VlmRecord(
            step=request.step, role=request.role, model=response.model, key=key,
            ordinal=ordinal, prompt=request.prompt, images=list(image_hashes),
            generation={"temperature": request.generation.temperature,
                        "top_p": request.generation.top_p,
                        "max_output_tokens": request.generation.max_output_tokens},
            answer=response.text,
            tokens=TokenCounts(input=response.input_tokens, output=response.output_tokens),
            latency_ms=cached_latency if cached_source else response.latency_ms,
            source=source,
            origin=source,
            injected=[Injected(kind=e["kind"], detail=e.get("detail", ""))
                      for e in response.injected])
        if self.sink is not None:
            self.sink(record)
        return record
