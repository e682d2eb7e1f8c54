"""SampleBuffer: bounded, ordered, overflow refused and counted, accepted never lost."""

import threading

from imutrack.orientation.sample import Sample, Vec3
from imutrack.service.buffer import SampleBuffer


def sample(k):
    return Sample(float(k), Vec3(0.0, 0.0, 0.0))


def test_overflow_refuses_new_and_keeps_accepted():
    buf = SampleBuffer(capacity=3)
    results = [buf.put(sample(k)) for k in range(5)]
    assert results == [True, True, True, False, False]
    assert buf.overflowed == 2 and buf.accepted == 3
    assert [s.t for s in buf.drain(0.0)] == [0.0, 1.0, 2.0]
    assert buf.drain(0.0) == []


def test_drain_waits_for_a_producer():
    buf = SampleBuffer()
    got = []
    consumer = threading.Thread(target=lambda: got.extend(buf.drain(timeout=10.0)))
    consumer.start()
    buf.put(sample(7))
    consumer.join(10.0)
    assert [s.t for s in got] == [7.0]


def test_concurrent_producer_loses_nothing():
    buf = SampleBuffer(capacity=10**6)
    n = 20000
    producer = threading.Thread(target=lambda: [buf.put(sample(k)) for k in range(n)])
    producer.start()
    received = []
    while len(received) < n:
        received.extend(s.t for s in buf.drain(timeout=1.0))
    producer.join()
    assert received == [float(k) for k in range(n)]
