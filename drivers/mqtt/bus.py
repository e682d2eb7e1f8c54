"""The one MQTT client of a process for each broker: its connection, subscriptions and publishes.

``bus_for(broker)`` gives the process's ``Bus`` for that broker, made at the first call: a
source's subscription, ``--publish`` and the simulator on one broker share one client and one
TCP connection (one client per broker per process; two URLs naming the same broker with other
credentials or TLS files are a ConfigError). The client is the Eclipse paho client
(``paho-mqtt`` 2.x, MQTT 3.1.1, clean session), the optional extra ``imutrack[mqtt]``.

Threads. A Bus runs from the first ``acquire()`` to the matching last ``release()``, in a
network thread of its own, the only one that touches the socket: it connects, waits for the
socket, reads and writes (so every message handler runs in that thread: keep handlers short,
they hold up the reading). Publishes come from any thread (the estimators', the publisher's)
and only queue the packet: paho's client is made for that (its publish and subscribe are
thread-safe against its network loop, which they wake through ``on_socket_register_write``,
paho's interface for an external event loop; here a socket pair the network thread also
waits on). No lock of ours is held around the socket, so a publishing estimator never waits
for the reading, nor the reading for 32 estimators. The client reads ahead (``READ_AHEAD``
bytes a ``recv``; paho alone asks the socket for a packet's first byte, its length bytes and
its body one ``recv`` at a time): every ``recv`` lets go of the GIL, and getting it back among
a fleet's estimator threads costs more than the read. After each read the socket is told
to acknowledge at once (TCP_QUICKACK, on Linux): a broker that sends with Nagle's algorithm
(mosquitto does unless ``set_tcp_nodelay true``) holds each message until the last one is
acknowledged, and a client that also publishes would otherwise delay its acknowledgements
(up to 40 ms) to ride on its next publish: the messages then came in bursts, one per
document published (measured: 33 ms apart at ``hz=30``). The loop is driven here (``loop_read`` /
``loop_write`` / ``loop_misc``), not by paho's ``loop_start``, so that connecting, backoff
and the on-connect hooks are ours (``drivers.live.Link``: the same counters as every source).

Connection. Every try is counted by a ``drivers.live.Link``: a broker that is down at start
is one warning on the ``imutrack.drivers`` logger, then retries with exponential backoff
(``BACKOFF_MIN`` .. ``BACKOFF_MAX`` s); a broker that refuses the connection (bad
credentials, not authorised) is tried again every ``REFUSED_RETRY`` s, and says why in
``last_error``. After every (re)connect the subscriptions are made again, then the
``on_connect`` hooks run (``--publish`` republishes its status and latest documents), in
the network thread.

Publishing is bounded: at most ``max_in_flight`` messages are on their way at once (written
to the socket but not yet sent, for QoS 0; not yet acknowledged, for QoS 1 and 2). A publish
beyond that, or while the broker is not connected, is refused and counted by reason in
``publish_dropped`` (documents are latest values: nothing is queued to be replayed later).
``status()`` reports the broker's ``state`` (connected, connecting, refused, stopped), the
link's counters, ``messages_in``, ``messages_out`` and the drops.
"""

from __future__ import annotations

import contextlib
import select
import socket
import ssl
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from imutrack.errors import ConfigError, SourceError, require

from ..live import Link
from .broker import Broker, default_client_id
from .topics import TopicFilter

__all__ = ["Bus", "Subscription", "bus_for", "buses"]

#: What needs the extra, in its one-line error.
PURPOSE = "MQTT (mqtt:// sources, --publish, simulate --mqtt)"

Handler = Callable[[str, bytes], None]


@dataclass(eq=False)
class Subscription:
    """One subscribed filter: ``handler(topic, payload)`` gets its messages, in the network thread."""

    topic_filter: TopicFilter
    qos: int
    handler: Handler


class Bus:
    """The client of one broker; see the module docstring."""

    BACKOFF_MIN = 0.1  # s
    BACKOFF_MAX = 5.0  # s
    REFUSED_RETRY = 30.0  # s between tries while the broker refuses the connection
    CONNECT_TIMEOUT = 5.0  # s, bound of the TCP connect and TLS handshake
    WAIT_S = 0.05  # s, longest wait for the socket: bounds the reaction to stop and to queued writes
    CLOSE_S = 1.0  # s given to the last writes (and the DISCONNECT) when the bus stops
    ROUTES_KEPT = 4096  # topics whose matching subscriptions are remembered (more are matched every time)

    def __init__(self, broker: Broker, max_in_flight: int = 1000) -> None:
        self._mqtt: Any = require("paho.mqtt.client", "mqtt", PURPOSE)
        self.broker = broker
        self.client_id = broker.client_id or default_client_id()
        self.max_in_flight = max_in_flight
        self.link = Link(self.BACKOFF_MIN, self.BACKOFF_MAX, name=f"MQTT broker {broker.url}")
        self.messages_in = 0
        self.messages_out = 0
        self.publish_dropped = {"not_connected": 0, "in_flight_full": 0, "refused": 0}
        self.handler_errors = 0
        self.refused: str | None = None  # why the broker refuses the connection, while it does
        self.refused_subscriptions: list[str] = []
        self._subscriptions: list[Subscription] = []
        self._routes: dict[str, tuple[Subscription, ...]] = {}  # topic -> the subscriptions it matches
        self._on_connect: list[Callable[[], None]] = []
        self._will: tuple[str, bytes, int, bool] | None = None
        self._ssl_context = _ssl_context(broker) if broker.tls else None
        self._client: Any = None
        self._lock = threading.Lock()  # the subscriptions, against the network thread's resubscribing
        self._counting = threading.Lock()  # the in-flight count and messages_out, from every publisher
        self._wake_r, self._wake_w = socket.socketpair()  # a publish wakes the network thread's select
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._users = 0
        self._users_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._up = False  # CONNACK accepted, socket open
        self._fresh = False  # connected since the hooks last ran
        self._in_flight = 0

    # -- configuration (before the first acquire) ------------------------------------------
    def set_will(self, topic: str, payload: bytes, qos: int = 0, retain: bool = True) -> None:
        """The message the broker publishes if this client dies without disconnecting."""
        if self._client is not None:
            raise RuntimeError("the will is set before the bus first connects")
        self._will = (topic, payload, qos, retain)

    def add_on_connect(self, hook: Callable[[], None]) -> None:
        """Run ``hook()`` after every (re)connect, in the network thread (it may publish)."""
        self._on_connect.append(hook)

    def remove_on_connect(self, hook: Callable[[], None]) -> None:
        with contextlib.suppress(ValueError):
            self._on_connect.remove(hook)

    def merge(self, broker: Broker) -> None:
        """Check that ``broker`` (another URL naming this broker) agrees with this bus's settings;
        adopt its client id if this bus has none yet and has not connected."""
        mine = self.broker
        if (broker.username, broker.password, broker.ca, broker.cert, broker.key) != (
                mine.username, mine.password, mine.ca, mine.cert, mine.key):
            raise ConfigError(f"two MQTT URLs name {mine.url} with different credentials or TLS files: imutrack keeps "
                              "one connection per broker, give them the same")
        if broker.client_id and broker.client_id != self.client_id:
            if mine.client_id or self._client is not None:
                raise ConfigError(f"two MQTT URLs name {mine.url} with different client_id ({self.client_id}, "
                                  f"{broker.client_id}): imutrack keeps one connection per broker")
            self.client_id = broker.client_id

    # -- subscriptions -----------------------------------------------------------------------
    def subscribe(self, topic_filter: TopicFilter, qos: int, handler: Handler) -> Subscription:
        """Subscribe ``handler`` to ``topic_filter`` (now if connected, and after every reconnect)."""
        subscription = Subscription(topic_filter, qos, handler)
        with self._lock:
            self._subscriptions = [*self._subscriptions, subscription]
            self._routes = {}
            if self._up:
                self._client.subscribe(topic_filter.text, qos)
        return subscription

    def unsubscribe(self, subscription: Subscription) -> None:
        with self._lock:
            self._subscriptions = [s for s in self._subscriptions if s is not subscription]
            self._routes = {}
            still = any(s.topic_filter.text == subscription.topic_filter.text for s in self._subscriptions)
            if self._up and not still:
                self._client.unsubscribe(subscription.topic_filter.text)

    # -- publishing ----------------------------------------------------------------------------
    def publish(self, topic: str, payload: bytes, qos: int = 0, retain: bool = False) -> bool:
        """Queue one message (from any thread; the network thread writes it); False, counted in
        ``publish_dropped``, when it is refused."""
        counting = self._counting
        with counting:
            if not self._up:
                self.publish_dropped["not_connected"] += 1
                return False
            if self._in_flight >= self.max_in_flight:
                self.publish_dropped["in_flight_full"] += 1
                return False
            self._in_flight += 1
        rc = self._client.publish(topic, payload, qos, retain).rc
        with counting:
            if rc != self._mqtt.MQTT_ERR_SUCCESS:
                self._in_flight -= 1
                self.publish_dropped["not_connected" if rc == self._mqtt.MQTT_ERR_NO_CONN else "refused"] += 1
                return False
            self.messages_out += 1
        return True

    @property
    def connected(self) -> bool:
        return self._up

    # -- lifecycle -----------------------------------------------------------------------------
    def acquire(self) -> None:
        """One more user: the first starts the network thread (returns at once; it connects in the background)."""
        with self._users_lock:
            self._users += 1
            if self._users > 1:
                return
            if self._client is None:
                self._client = self._make_client()
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name=f"imutrack-mqtt-{self.broker.host}", daemon=True)
            self._thread.start()

    def release(self, timeout: float = 5.0) -> None:
        """One user fewer: the last disconnects cleanly (the will is not sent) and stops the thread."""
        with self._users_lock:
            if self._users == 0:
                return
            self._users -= 1
            if self._users:
                return
            self._stop.set()
            thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout)

    def _make_client(self):
        mqtt = self._mqtt
        client = _read_ahead_class(mqtt)(mqtt.CallbackAPIVersion.VERSION2, client_id=self.client_id,
                                         protocol=mqtt.MQTTv311, clean_session=True)
        client.connect_timeout = self.CONNECT_TIMEOUT
        client.max_inflight_messages_set(self.max_in_flight)
        if self.broker.username is not None:
            client.username_pw_set(self.broker.username, self.broker.password)
        if self._ssl_context is not None:
            client.tls_set_context(self._ssl_context)
        if self._will is not None:
            topic, payload, qos, retain = self._will
            client.will_set(topic, payload, qos, retain)
        client.on_connect = self._connected
        client.on_message = self._message
        client.on_publish = self._published
        client.on_subscribe = self._subscribed
        client.on_socket_register_write = self._wake
        return client

    def _wake(self, client, userdata, sock) -> None:
        """paho has packets to write (called by the publishing thread): wake the network thread's select."""
        with contextlib.suppress(BlockingIOError):  # full: the network thread is woken already
            self._wake_w.send(b"\0")

    # -- the network thread --------------------------------------------------------------------
    def _run(self) -> None:
        link, stop, client = self.link, self._stop, self._client
        while not stop.is_set():
            link.attempt()
            try:
                with self._counting:
                    self._in_flight = 0
                client.forget_read_ahead()  # of the connection before
                client.connect(self.broker.host, self.broker.port, keepalive=round(self.broker.keepalive))
            except (OSError, ValueError) as exc:  # refused, unreachable, timed out, TLS (ssl.SSLError is an OSError)
                link.fail(f"cannot connect: {exc}")
                link.wait(stop)
                continue
            lost = self._serve()
            self._up = False
            if stop.is_set():
                break
            link.fail(lost)
            link.wait(stop, self.REFUSED_RETRY if self.refused else 0.0)
        self._close()
        link.down()

    def _serve(self) -> str:
        """Read and write until the connection ends or the bus stops; why it ended."""
        mqtt, client, stop, wake = self._mqtt, self._client, self._stop, self._wake_r
        success = mqtt.MQTT_ERR_SUCCESS
        while not stop.is_set():
            sock = client.socket()
            if sock is None:
                return self.refused or "the broker closed the connection"
            # read already (by the read-ahead, or TLS bytes decrypted): no need to wait for the socket
            readable = client.read_ahead > 0 or bool(getattr(sock, "pending", lambda: 0)())
            if not readable:
                try:
                    ready, _, _ = select.select([sock, wake], [sock] if client.want_write() else [], [], self.WAIT_S)
                except (OSError, ValueError) as exc:
                    return f"connection lost: {exc}"
                if wake in ready:
                    with contextlib.suppress(BlockingIOError):
                        wake.recv(4096)
                readable = sock in ready
            rc = client.loop_read() if readable else success
            if rc == success and client.want_write():
                rc = client.loop_write()
            if rc == success:
                rc = client.loop_misc()
            if rc != success:
                return self.refused or f"connection lost: {mqtt.error_string(rc)}"
            if self._fresh:
                self._fresh = False
                for hook in tuple(self._on_connect):
                    try:
                        hook()
                    except Exception:  # a hook's failure must not take the connection down
                        self.handler_errors += 1
        return "stopped"

    def _close(self) -> None:
        """Disconnect cleanly (the broker then drops the will), after the writes already queued."""
        client = self._client
        with self._counting:
            self._up = False
        if client.socket() is not None:
            client.disconnect()  # queued; written here
        deadline = time.monotonic() + self.CLOSE_S
        while client.socket() is not None and client.want_write() and time.monotonic() < deadline:
            client.loop_write()
            if client.want_write():
                time.sleep(0.005)
        sock = client.socket()
        if sock is not None:  # the last writes did not go out in time: close without a DISCONNECT
            sock.close()

    # -- paho's callbacks (in the network thread) ------------------------------------------------
    def _connected(self, client, userdata, flags, reason_code, properties) -> None:
        if reason_code.is_failure:
            self.refused = f"the broker refused the connection: {reason_code}"
            return
        self.refused = None
        with self._lock:  # a subscribe() now either is in the list or sees the connection up
            self._up = True
            subscriptions = self._subscriptions
        self._fresh = True
        self.link.up()
        if subscriptions:
            client.subscribe([(s.topic_filter.text, s.qos) for s in subscriptions])

    def _subscribed(self, client, userdata, mid, reason_codes, properties) -> None:
        refused = [str(code) for code in reason_codes if code.is_failure]
        if refused:
            self.refused_subscriptions = refused
            self.link.last_error = f"the broker refused a subscription: {', '.join(refused)}"

    def _message(self, client, userdata, message) -> None:
        self.messages_in += 1
        try:
            topic = message.topic
        except UnicodeDecodeError:
            self.handler_errors += 1
            return
        payload = message.payload
        routes = self._routes
        matched = routes.get(topic)
        if matched is None:
            matched = tuple(s for s in self._subscriptions if s.topic_filter.matches(topic))
            if len(routes) < self.ROUTES_KEPT:
                routes[topic] = matched
        for subscription in matched:
            try:
                subscription.handler(topic, payload)
            except Exception:  # never expected: a handler counts its own bad input
                self.handler_errors += 1

    def _published(self, client, userdata, mid, reason_code, properties) -> None:
        with self._counting:
            if self._in_flight > 0:
                self._in_flight -= 1

    # -- reporting -----------------------------------------------------------------------------
    @property
    def state(self) -> str:
        """connected, connecting, refused (the broker refuses this client), or stopped."""
        if self._up:
            return "connected"
        if self._thread is None:
            return "stopped"
        return "refused" if self.refused else "connecting"

    def status(self) -> dict:
        """The broker's state and the client's counters (see the module docstring)."""
        return {
            "broker": self.broker.url,
            "client_id": self.client_id,
            "state": self.state,
            **self.link.stats(),
            "messages_in": self.messages_in,
            "messages_out": self.messages_out,
            "in_flight": self._in_flight,
            "publish_dropped": dict(self.publish_dropped),
            "handler_errors": self.handler_errors,
            "subscriptions": [s.topic_filter.text for s in self._subscriptions],
            "refused_subscriptions": list(self.refused_subscriptions),
        }


_READ_AHEAD_CLASSES: dict[Any, type] = {}
#: Linux's TCP_QUICKACK (None elsewhere): acknowledge what was read at once (see the module docstring).
_QUICKACK: int | None = getattr(socket, "TCP_QUICKACK", None)


def _read_ahead_class(mqtt: Any) -> type:
    """paho's Client (module ``mqtt``) reading the socket READ_AHEAD bytes a ``recv`` (see the module
    docstring). It overrides ``Client._sock_recv``, paho 2.x's one place that reads the socket (the
    version is pinned: >=2.1,<3); what it raises (BlockingIOError, ConnectionError) is paho's own."""
    known = _READ_AHEAD_CLASSES.get(mqtt)
    if known is not None:
        return known

    class ReadAheadClient(mqtt.Client):
        READ_AHEAD = 65536  # bytes asked of the socket at a time

        def __init__(self, *args, **kwargs) -> None:
            super().__init__(*args, **kwargs)
            self._ahead = b""
            self._ahead_at = 0

        @property
        def read_ahead(self) -> int:
            """Bytes read from the socket that paho has not taken yet."""
            return len(self._ahead) - self._ahead_at

        def forget_read_ahead(self) -> None:
            self._ahead, self._ahead_at = b"", 0

        def _sock_recv(self, bufsize: int) -> bytes:
            data, at = self._ahead, self._ahead_at
            if at >= len(data):
                data, at = super()._sock_recv(self.READ_AHEAD), 0
                if not data:  # the broker closed the connection: paho's "connection lost"
                    return data
                if _QUICKACK is not None:
                    with contextlib.suppress(OSError, AttributeError):
                        self._sock.setsockopt(socket.IPPROTO_TCP, _QUICKACK, 1)
            chunk = data[at:at + bufsize]
            self._ahead, self._ahead_at = data, at + len(chunk)
            return chunk

    _READ_AHEAD_CLASSES[mqtt] = ReadAheadClient
    return ReadAheadClient


def _ssl_context(broker: Broker) -> ssl.SSLContext:
    """TLS that verifies the broker (``ca`` or the system's trust store) and its host name."""
    try:
        context = ssl.create_default_context(cafile=broker.ca)
        if broker.cert:
            context.load_cert_chain(broker.cert, broker.key)
    except (OSError, ValueError) as exc:  # ssl.SSLError is an OSError
        raise SourceError(f"{broker.url}: cannot use the TLS files (ca={broker.ca}, cert={broker.cert}): "
                          f"{exc}") from None
    return context


_BUSES: dict[tuple, Bus] = {}
_BUSES_LOCK = threading.Lock()


def bus_for(broker: Broker) -> Bus:
    """The process's Bus for ``broker`` (made at the first call; later ones must agree with it)."""
    with _BUSES_LOCK:
        bus = _BUSES.get(broker.key_of_connection)
        if bus is None:
            bus = _BUSES[broker.key_of_connection] = Bus(broker)
        else:
            bus.merge(broker)
        return bus


def buses() -> list[Bus]:
    """Every Bus of the process."""
    with _BUSES_LOCK:
        return list(_BUSES.values())
