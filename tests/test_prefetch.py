"""prefetched: a producer thread a bounded number of items ahead; order, errors and early stops."""

from __future__ import annotations

import threading

import pytest

from imutrack.service.commands.common import prefetched


def test_items_arrive_in_order_and_the_producer_stays_at_most_depth_ahead():
    produced = []
    consumed = []

    def items():
        for k in range(50):
            produced.append(k)
            yield k

    for k in prefetched(items(), depth=2):
        # The producer may hold one item it is trying to put, beyond the depth in the queue.
        assert len(produced) - len(consumed) <= 2 + 2
        consumed.append(k)
    assert consumed == list(range(50))


def test_the_producers_error_reaches_the_consumer():
    def items():
        yield 1
        raise ValueError("broken generator")

    got = []
    with pytest.raises(ValueError, match="broken generator"):
        for k in prefetched(items()):
            got.append(k)
    assert got == [1]


def test_stopping_early_ends_the_producer():
    def forever():
        k = 0
        while True:
            yield k
            k += 1

    for k in prefetched(forever(), depth=1):
        if k == 3:
            break
    assert not any(t.name == "imutrack-prefetch" and t.is_alive() for t in threading.enumerate())
