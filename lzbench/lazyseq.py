"""A read-only sequence whose items are made when indexed: the one place its indexing rules live.

Streamed splits (the crop cache, the runner's items, a method's checked view) hand `fit` a view that
makes each item on access instead of a list that holds them all. A subclass gives `__len__` and
`item(i)` for 0 <= i < len; this class adds negative indices, slices (lists) and iteration.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import TypeVar, overload

T = TypeVar("T")


class LazySequence(Sequence[T]):
    def __len__(self) -> int:
        raise NotImplementedError

    def item(self, i: int) -> T:
        """Item `i`, 0 <= i < len(self), made now (nothing is kept between calls unless the subclass does)."""
        raise NotImplementedError

    @overload
    def __getitem__(self, i: int) -> T: ...
    @overload
    def __getitem__(self, i: slice) -> list[T]: ...
    def __getitem__(self, i: int | slice) -> T | list[T]:
        if isinstance(i, slice):
            return [self.item(j) for j in range(*i.indices(len(self)))]
        n = len(self)
        if not -n <= i < n:
            raise IndexError(i)
        return self.item(i % n)

    def __iter__(self) -> Iterator[T]:
        for i in range(len(self)):
            yield self.item(i)
