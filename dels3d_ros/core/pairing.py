"""Exact-stamp pairing of messages from several inputs (the part of message_filters' synchronizers the
nodes need; message_filters has no wheel here). Every derived message keeps the camera image's stamp,
so inputs of one frame carry the same stamp and pair exactly; a bounded cache drops the oldest."""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Hashable, Sequence
from dataclasses import dataclass, field
from typing import Any


@dataclass
class ExactStampPairer:
    """Collects items by stamp until every input has one, then hands the set over (and forgets older stamps).

    At most `capacity` incomplete stamps are held; a new one beyond that evicts the oldest (counted in
    `evicted`). An item for a stamp already handed over or evicted is counted in `late` and ignored."""

    inputs: Sequence[Hashable]
    capacity: int = 10
    evicted: int = 0
    late: int = 0
    _pending: OrderedDict = field(default_factory=OrderedDict, repr=False)
    _done_up_to: int | None = field(default=None, repr=False)
    _arrival: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if len(set(self.inputs)) != len(self.inputs) or len(self.inputs) < 2:
            raise ValueError(f"pairing needs at least two distinct inputs, got {list(self.inputs)}")
        if self.capacity < 1:
            raise ValueError(f"pairing capacity must be >= 1, got {self.capacity}")

    def add(self, name: Hashable, stamp_ns: int, item: Any, arrival: float = 0.0) -> dict[Hashable, Any] | None:
        """Add one input's item (arrival: when, on the caller's clock); returns {input: item} once the stamp is
        complete, else None."""
        if name not in self.inputs:
            raise KeyError(f"unknown input {name!r} (inputs: {list(self.inputs)})")
        if self._done_up_to is not None and stamp_ns <= self._done_up_to and stamp_ns not in self._pending:
            self.late += 1
            return None
        slot = self._pending.setdefault(stamp_ns, {})
        self._arrival.setdefault(stamp_ns, arrival)
        slot[name] = item
        if len(slot) == len(self.inputs):
            self._forget(stamp_ns)
            # each input arrives in stamp order, so an older stamp still missing an input never completes
            for old in [s for s in self._pending if s < stamp_ns]:
                self._forget(old)
                self.evicted += 1
            self._done_up_to = stamp_ns if self._done_up_to is None else max(self._done_up_to, stamp_ns)
            return slot
        while len(self._pending) > self.capacity:
            self._forget(next(iter(self._pending)))
            self.evicted += 1
        return None

    def take_stale(self, having: Hashable, arrived_before: float) -> list[tuple[int, dict[Hashable, Any]]]:
        """The incomplete stamps that hold input `having` and arrived before the given time, oldest first:
        removed, and their missing inputs will count as late."""
        stale = [(s, slot) for s, slot in self._pending.items()
                 if having in slot and self._arrival[s] < arrived_before]
        for s, _ in stale:
            self._forget(s)
            self._done_up_to = s if self._done_up_to is None else max(self._done_up_to, s)
        return stale

    def _forget(self, stamp_ns: int) -> dict:
        self._arrival.pop(stamp_ns, None)
        return self._pending.pop(stamp_ns)

    @property
    def pending(self) -> int:
        return len(self._pending)
