"""Hypothesis fuzzing of every parser: random bytes, truncation, bit flips, garbage between frames.

Properties: nothing raises out of ``feed``; every decoded value is finite; and after
one corrupted spot the parser is back in step: the last frames of the stream decode
exactly as they do on their own.
"""

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from imutrack.drivers.protocols import PROTOCOLS, encoder, make_parser
from imutrack.orientation.sample import Sample, Vec3

#: protocol -> (parser options, encoder options)
OPTIONS = {
    "witmotion": ({"mag_scale": 0.1, "frames": "51,52,53,54,59"}, {"mag_scale": 0.1}),
    "xsens": ({"mag_scale": 50.0}, {"mag_scale": 50.0}),
    "ximu3": ({"mag_scale": 1.0}, {"mag_scale": 1.0}),
    "text": ({"columns": "t,ax,ay,az,gx,gy,gz,mx,my,mz"}, {}),
}
NAMES = [n for n in PROTOCOLS if n != "auto"]
FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
N_FRAMES = 8
TAIL = 3  # frames at the end that must come through whatever happened before

component = st.floats(-30.0, 30.0, allow_nan=False)
vec = st.tuples(component, component, component)


def parser(name):
    return make_parser(name, **OPTIONS.get(name, ({}, {}))[0])


def finite(samples):
    return all(math.isfinite(x) for s in samples for v in (s.gyr, s.acc or (), s.mag or ()) for x in v) and all(
        math.isfinite(s.t) for s in samples)


def feed_in_chunks(p, data, sizes):
    out, i, k = [], 0, 0
    while i < len(data):
        size = sizes[k % len(sizes)]
        out += p.feed(data[i:i + size], float(i))
        i, k = i + size, k + 1
    return out


@pytest.mark.parametrize("name", NAMES + ["auto"])
@FUZZ
@given(data=st.binary(max_size=3000), sizes=st.lists(st.integers(1, 700), min_size=1, max_size=8))
def test_random_bytes_never_raise_and_never_give_nonfinite(name, data, sizes):
    p = parser(name) if name != "auto" else make_parser("auto", mag_scale=1.0, columns="t,gx,gy,gz")
    out = feed_in_chunks(p, data, sizes)
    assert finite(out)
    assert all(isinstance(v, int) for k, v in p.stats().items() if k in ("frames_good", "frames_bad"))


def frames_for(name, gyrs):
    enc = encoder(name)
    q = (math.cos(0.3), 0.0, math.sin(0.3), 0.0)
    return [enc(Sample(1.0 + 0.01 * k, Vec3(*g), Vec3(0.1, -0.2, 9.8), Vec3(20.0, -3.0, -40.0)), q,
                **OPTIONS.get(name, ({}, {}))[1]) for k, g in enumerate(gyrs)]


corruption = st.one_of(
    st.tuples(st.just("garbage"), st.binary(min_size=1, max_size=60)),
    st.tuples(st.just("truncate"), st.floats(0.0, 0.99)),
    st.tuples(st.just("flip"), st.tuples(st.floats(0.0, 0.999), st.integers(0, 7))),
)


@pytest.mark.parametrize("name", NAMES)
@FUZZ
@given(gyrs=st.lists(vec, min_size=N_FRAMES, max_size=N_FRAMES), where=st.integers(0, N_FRAMES - TAIL - 2),
       how=corruption, sizes=st.lists(st.integers(1, 300), min_size=1, max_size=5))
def test_parser_recovers_after_corruption(name, gyrs, where, how, sizes):
    frames = frames_for(name, gyrs)
    kind, arg = how
    f = frames[where]
    if kind == "garbage":
        frames[where] = f + arg
    elif kind == "truncate":
        frames[where] = f[: int(arg * len(f))]
    else:
        pos, bit = arg
        k = int(pos * len(f))
        frames[where] = f[:k] + bytes((f[k] ^ (1 << bit),)) + f[k + 1:]
    out = feed_in_chunks(parser(name), b"".join(frames), sizes)
    assert finite(out)
    expected = parser(name).feed(b"".join(frames[-TAIL:]), 0.0)
    assert len(expected) == TAIL
    assert [s.gyr for s in out[-TAIL:]] == [s.gyr for s in expected]


@pytest.mark.parametrize("name", NAMES)
@FUZZ
@given(gyrs=st.lists(vec, min_size=3, max_size=3), sizes=st.lists(st.integers(1, 50), min_size=1, max_size=5))
def test_chunking_does_not_change_the_result(name, gyrs, sizes):
    data = b"".join(frames_for(name, gyrs))
    whole = parser(name).feed(data, 0.0)
    chunked = feed_in_chunks(parser(name), data, sizes)
    assert [s.gyr for s in chunked] == [s.gyr for s in whole]
    assert len(whole) == 3
