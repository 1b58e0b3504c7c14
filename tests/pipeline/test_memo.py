"""Caches keyed by identity: one result per object, never another object's, bounded."""

from __future__ import annotations

from mocap.pipeline.memo import per_object


def test_one_result_per_object_and_never_an_equal_objects() -> None:
    calls: list[tuple[int, ...]] = []

    @per_object(maxsize=2)
    def total(values: list[int]) -> int:
        calls.append(tuple(values))
        return sum(values)

    a, b = [1, 2], [1, 2]
    assert total(a) == 3 and total(a) == 3
    assert len(calls) == 1
    assert total(b) == 3  # equal but another object: worked out again
    assert len(calls) == 2
    c = [5]
    assert total(c) == 5  # a third object pushes out the least recently used (a)
    assert total(b) == 3 and len(calls) == 3
    assert total(a) == 3 and len(calls) == 4
