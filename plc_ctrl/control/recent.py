"""What the controller keeps of its past, for a process that runs for weeks: the newest items only.

``Recent`` is an append-only record that keeps at most ``keep`` items, oldest first, and counts the
ones it dropped. It reads as the list it replaces does (``len``, iteration, ``[-1]``, ``[-20:]``,
``== [...]``); appending is O(1) (a deque with a maxlen). Readers that follow it — a reader that
remembers how far it read, instead of an index into a list that no longer starts at the first
item — use ``total`` (every item ever appended) and ``since(n)``.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Iterator, Sequence
from itertools import islice
from typing import TypeVar, overload

T = TypeVar("T")


class Recent(Sequence[T]):
    """The newest ``keep`` items appended, oldest first; ``dropped`` counts the older ones."""

    def __init__(self, keep: int, items: Iterable[T] = ()):
        if keep < 1:
            raise ValueError(f"Recent: keep must be at least 1, got {keep}")
        self._items: deque[T] = deque(maxlen=keep)
        self.dropped = 0
        for x in items:
            self.append(x)

    @property
    def keep(self) -> int:
        return self._items.maxlen  # type: ignore[return-value]

    @property
    def total(self) -> int:
        """How many items were ever appended (the position the next one takes)."""
        return self.dropped + len(self._items)

    def append(self, item: T) -> None:
        if len(self._items) == self._items.maxlen:
            self.dropped += 1
        self._items.append(item)

    def clear(self) -> None:
        """Forget every kept item (counted as dropped: ``total`` still counts every append)."""
        self.dropped += len(self._items)
        self._items.clear()

    def since(self, n: int) -> tuple[list[T], int]:
        """(the kept items appended at position ``n`` or later, how many of those were dropped
        before they could be read) — for a reader that last stopped at ``total == n``."""
        return self._last(max(0, self.total - max(n, self.dropped))), max(0, self.dropped - n)

    def _last(self, k: int) -> list[T]:
        out = list(islice(reversed(self._items), k))
        out.reverse()
        return out

    def __len__(self) -> int:
        return len(self._items)

    def __iter__(self) -> Iterator[T]:
        return iter(self._items)

    def __reversed__(self) -> Iterator[T]:
        return reversed(self._items)

    @overload
    def __getitem__(self, i: int) -> T: ...

    @overload
    def __getitem__(self, i: slice) -> list[T]: ...

    def __getitem__(self, i: int | slice) -> T | list[T]:
        if not isinstance(i, slice):
            return self._items[i]  # O(1) near either end, as a list's reader uses it
        n = len(self._items)
        start, stop, step = i.indices(n)
        if step != 1:
            return list(self._items)[i]
        if stop <= start:
            return []
        if start >= n // 2:  # a tail ([-20:]): walk from the newest end
            return self._last(n - start)[: stop - start]
        return list(islice(self._items, start, stop))

    def __eq__(self, other: object) -> bool:
        if isinstance(other, (list, Recent)):
            return list(self._items) == list(other)
        return NotImplemented

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"Recent(keep={self.keep}, dropped={self.dropped}, {list(self._items)!r})"
