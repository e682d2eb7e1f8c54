"""Simulated IMUs on an MQTT broker: each publishes its samples at their real rate, as a device on Wi-Fi does.

``MqttDevices(url, devices=N, ...)`` takes an ``mqtt://`` (or ``mqtts://``) URL whose topic is
one device's (``mqtt://127.0.0.1:1883/lab/imu1``) or, for several, has one ``+`` level that
stands for each device's name, ``imu1`` .. ``imuN`` (``mqtt://127.0.0.1:1883/lab/+/imu`` ->
``lab/imu1/imu``, ...). Device k (from 0) is a SimSource of the profile with seed ``seed + k``
(the "random" and "bursts" motions differ; the others are the same motion). Each sample is
one message: an ``$IMU`` line (``payload="imuline"``, drivers.protocols.imuline) or an
imutrack JSON sample (``payload="json"``, drivers.mqtt.payload), published with the URL's
``qos`` (default 0) on the process's client of that broker (drivers.mqtt.bus).

``run(stop)`` waits until the broker is connected, then publishes sample k of every device
at start + k / rate (/ speed) on the host's monotonic clock, until ``stop`` is set (samples
due while the broker is gone are dropped, counted in ``dropped``, as a device's would be).
``on_sample(k_device, sample, q_true, published_at)`` is called after each publish, for
measurements (q_true: the true orientation, w x y z, sensor-to-ENU).
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable

from imutrack.drivers.mqtt.broker import CONNECTION_OPTIONS, SCHEMES, broker_of
from imutrack.drivers.mqtt.bus import bus_for
from imutrack.drivers.mqtt.topics import check_topic
from imutrack.drivers.protocols.imuline import encode as encode_line
from imutrack.drivers.url import Number, Option, SourceUrl
from imutrack.errors import UsageError
from imutrack.orientation.sample import Sample

from .imu import ImuSpec
from .source import SimSource

__all__ = ["MqttDevices", "PAYLOADS", "URL_OPTIONS"]

#: The payload kinds a simulated device can send.
PAYLOADS = ("imuline", "json")
#: The options of the URL (besides the connection options of drivers.mqtt.broker).
URL_OPTIONS = (Option("qos", Number(at_least=0, at_most=2, integer=True)), *CONNECTION_OPTIONS)

OnSample = Callable[[int, Sample, tuple, float], None]


def encode_json(sample: Sample) -> bytes:
    """The imutrack JSON sample of ``sample`` (drivers.mqtt.payload)."""
    body: dict = {"t": sample.t, "gyr": list(sample.gyr)}
    if sample.acc is not None:
        body["acc"] = list(sample.acc)
    if sample.mag is not None:
        body["mag"] = list(sample.mag)
    return json.dumps(body).encode()


class MqttDevices:
    """``devices`` simulated IMUs publishing on the broker of ``url``; see the module docstring."""

    #: s of simulated time generated per chunk.
    CHUNK_S = 0.05
    #: s, the shortest sleep between two instants (as SimSource.WAKE_S).
    WAKE_S = 0.001
    #: s to wait for the broker before giving up.
    CONNECT_WAIT_S = 30.0

    def __init__(self, url: str, *, devices: int = 1, profile: str = "random", rate_hz: float = 200.0, seed: int = 0,
                 spec: ImuSpec | None = None, payload: str = "imuline", speed: float = 1.0) -> None:
        parsed = SourceUrl.parse(url)
        if parsed.scheme not in SCHEMES:
            raise parsed.error("--mqtt takes mqtt://BROKER[:PORT]/TOPIC (or mqtts://), e.g. "
                               "mqtt://127.0.0.1:1883/lab/imu1")
        options = parsed.options(URL_OPTIONS)
        broker, topic = broker_of(parsed, options)
        if payload not in PAYLOADS:
            raise UsageError(f"payload must be one of {', '.join(PAYLOADS)}, got {payload!r}")
        if devices < 1:
            raise UsageError(f"devices must be at least 1, got {devices}")
        levels = topic.split("/")
        if levels.count("+") > 1 or "#" in topic:
            raise parsed.error("the topic has at most one + level (each device's name), and no #")
        if "+" in levels:
            self.names = [f"imu{k + 1}" for k in range(devices)]
            self.topics = ["/".join(name if level == "+" else level for level in levels) for name in self.names]
        elif devices == 1:
            self.names, self.topics = [levels[-1]], [topic]
        else:
            raise parsed.error(f"{devices} devices need a + level in the topic for their names, e.g. lab/+/imu")
        try:
            for each in self.topics:
                check_topic(each)
        except ValueError as exc:
            raise parsed.error(str(exc)) from None
        self.qos = int(options.get("qos", 0))
        self.url = f"{broker.url}/{topic}"
        self.sources = [SimSource(profile, rate_hz=rate_hz, seed=seed + k, spec=spec, speed=speed)
                        for k in range(devices)]
        self.rate_hz = float(rate_hz)
        self.speed = float(speed)
        self._encode = encode_line if payload == "imuline" else encode_json
        self.bus = bus_for(broker)
        self.published = 0
        self.dropped = 0

    def run(self, stop: threading.Event, on_sample: OnSample | None = None) -> None:
        """Publish until ``stop`` is set (see the module docstring); UsageError if the broker never connects."""
        bus = self.bus
        bus.acquire()
        try:
            deadline = time.monotonic() + self.CONNECT_WAIT_S
            while not bus.connected:
                if stop.wait(0.01):
                    return
                if time.monotonic() > deadline:
                    raise UsageError(f"cannot connect to {bus.broker.url}: {bus.link.last_error}")
            self._publish(stop, on_sample)
        finally:
            bus.release()

    def _publish(self, stop: threading.Event, on_sample: OnSample | None) -> None:
        chunk = max(1, round(self.rate_hz * self.CHUNK_S))
        publish, encode, qos, topics = self.bus.publish, self._encode, self.qos, self.topics
        start = time.monotonic()
        k = 0
        while not stop.is_set():
            batches = [source.imu.next_batch(chunk) for source in self.sources]
            columns = [(list(batch.samples()), truth.q.tolist()) for batch, truth in batches]
            for row in range(chunk):
                due = start + (k + row) / self.rate_hz / self.speed
                while (wait := due - time.monotonic()) > 0.0:
                    if stop.wait(min(max(wait, self.WAKE_S), 0.1)):
                        return
                for device, (samples, truth) in enumerate(columns):
                    sample = samples[row]
                    if publish(topics[device], encode(sample), qos):
                        self.published += 1
                    else:
                        self.dropped += 1
                    if on_sample is not None:
                        on_sample(device, sample, truth[row], time.monotonic())
            k += chunk
