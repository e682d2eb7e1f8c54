"""A serial-port IMU as a Source: open without resetting the board, parse, stamp, survive unplugging.

``SerialSource(path, baud, parity, protocol, rate_hz, **protocol_options)`` reads the
port in its ``run`` thread:

* Opening: the port is configured with ``do_not_open``, DTR and RTS are set low
  before ``open()`` (an Arduino or ESP32 auto-reset circuit fires on DTR/RTS
  asserting), and it is opened with ``exclusive=True`` (an advisory lock: a second
  imutrack, or another program that locks, cannot read the same port). Linux may
  still pulse DTR when the device node is opened; the text protocols skip boot
  noise for that reason.
* Reading: the source is a ``PolledSource``: it never blocks and has no thread of its
  own. A ``drivers.poller.Poller`` waits for its port (and every other port of the
  process) to be readable, and ``poll`` reads what is there (at most ``READ_SIZE``
  bytes, non-blocking). Reads are at least ``READ_INTERVAL`` apart: a device that sends
  faster (a 1 kHz IMU: a line a millisecond) is read a few lines at a time, one wake-up
  and one parse for them all, at the cost of at most that much latency. ``run`` drives
  the source alone with a poller of its own, and returns within ``Poller.MAX_WAIT_S``
  after ``stop`` is set. Where the port has no selectable file descriptor (pyserial on
  Windows) it is read with pyserial's own non-blocking read, every ``READ_INTERVAL``.
* Time: samples of protocols with a device clock keep it; the others get host
  arrival times smoothed by ``drivers.timestamps.HostClock``. Either way the times
  pass through a ``TimeGuard``, so the sink never sees a repeated, backward or huge
  step.
* Unplug: an ``OSError`` from the port, or a port readable with nothing to read (a USB
  unplug, a closed pty) closes it, status becomes disconnected, and it is reopened with exponential
  backoff from ``BACKOFF_MIN`` to ``BACKOFF_MAX`` seconds, on the same path (use a
  ``/dev/serial/by-id/...`` name: it survives re-enumeration). After a reopen the
  parser drops its partial record and the time guard rebases.

Connection state, reconnect counters, the measured rate and liveness are kept by
``drivers.live`` (``status()`` reports them under the names every live source uses).
``open_url`` opens a ``serial://`` URL (``imutrack.drivers.open_source``).
"""

from __future__ import annotations

import contextlib
import errno
import io
import os
from collections.abc import Callable

import serial

from imutrack.errors import PortOpenError
from imutrack.orientation.sample import Sample

from .live import Link, SampleFlow, live_status
from .protocols import PROTOCOLS, make_parser
from .source import PolledSource, PollWait, Sink
from .timestamps import HostClock, TimeGuard
from .url import TEXT, Choice, Number, Option, SourceUrl

__all__ = ["SerialSource", "open_port", "open_url", "PARITIES", "URL_OPTIONS"]

PARITIES = {"N": serial.PARITY_NONE, "E": serial.PARITY_EVEN, "O": serial.PARITY_ODD,
            "M": serial.PARITY_MARK, "S": serial.PARITY_SPACE}


def open_port(path: str, baud: int = 115200, parity: str = "N", timeout: float = 0.1) -> serial.Serial:
    """Open ``path`` exclusively with DTR/RTS low; raises PortOpenError with a clear reason."""
    port = serial.Serial()
    port.port = path
    port.baudrate = baud
    port.parity = PARITIES[parity]
    port.timeout = timeout
    port.exclusive = True
    port.dtr = False
    port.rts = False
    try:
        port.open()
    except (serial.SerialException, OSError) as exc:
        raise PortOpenError(_describe_open_error(path, exc)) from exc
    return port


def _describe_open_error(path: str, exc: Exception) -> str:
    code = getattr(exc, "errno", None)
    text = str(exc)
    if "exclusively lock" in text or code in (errno.EAGAIN, errno.EWOULDBLOCK):
        return f"{path} is busy: another program (or another imutrack source) has it open exclusively ({text})"
    if code == errno.ENOENT or "No such file" in text:
        return f"{path} does not exist (device unplugged, or a different name?) ({text})"
    if code == errno.EACCES or "Permission denied" in text:
        return f"no permission to open {path} (on Linux add the user to the dialout group) ({text})"
    return f"cannot open {path}: {text}"


class SerialSource(PolledSource):
    """Samples from an IMU on a serial port; see the module docstring."""

    kind = "serial"
    READ_TIMEOUT = 0.1  # s, the bound of a blocking read of the open port (the source itself never blocks)
    READ_SIZE = 4096  # bytes, most read at once
    READ_INTERVAL = PolledSource.POLL_INTERVAL  # s, the shortest time between two reads (bytes arriving sooner
    # wait for the next)
    BACKOFF_MIN = 0.1  # s, first wait before reopening
    BACKOFF_MAX = 2.0  # s, longest wait between reopen attempts
    LIVE_WINDOW = 2.0  # s without a sample after which the source is not live
    SILENCE_RESET = 1.0  # s without bytes after which the host clock restarts its fit

    def __init__(self, path: str, baud: int = 115200, parity: str = "N", protocol: str = "auto",
                 rate_hz: float | None = None, **protocol_options) -> None:
        if not isinstance(baud, int) or isinstance(baud, bool) or baud <= 0:
            raise ValueError(f"baud must be a positive integer, got {baud!r}")
        if parity not in PARITIES:
            raise ValueError(f"parity must be one of {', '.join(PARITIES)}, got {parity!r}")
        self.path = path
        self.baud = baud
        self.parity = parity
        self.protocol = protocol
        self._rate_hz = rate_hz
        self._parser = make_parser(protocol, **protocol_options)
        self._clock = HostClock(rate_hz)
        self._guard = TimeGuard(nominal_period=None if rate_hz is None else 1.0 / rate_hz)
        self._port: serial.Serial | None = None
        self._fd: int | None = None  # the open port's file descriptor
        self._retry_at = 0.0  # s, time.monotonic: the next try to open the port
        self.link = Link(self.BACKOFF_MIN, self.BACKOFF_MAX, name=self.name)
        self.flow = SampleFlow(self.LIVE_WINDOW)
        self._last_bytes_at: float | None = None
        #: Called with every chunk of bytes as read, before parsing (``imutrack record --raw``).
        self.raw_sink: Callable[[bytes], object] | None = None

    @property
    def name(self) -> str:
        return f"serial://{self.path}?baud={self.baud}&protocol={self.protocol}"

    @property
    def sensors(self) -> frozenset[str]:
        """Sensors seen in the samples so far, or what the protocol is configured for before any."""
        return frozenset(self.flow.seen) if self.flow.seen else self._parser.sensors

    @property
    def nominal_rate_hz(self) -> float | None:
        return self._rate_hz

    def poll(self, sink: Sink, now: float) -> PollWait:
        port = self._port
        if port is None:
            if now < self._retry_at:
                return None, self._retry_at
            if not self._open():
                self._retry_at = now + self.link.next_delay()
                return None, self._retry_at
            return self._next_read(now)
        fd = self._fd
        try:
            # No descriptor to select on (Windows): pyserial's read with timeout 0 returns what has arrived.
            data = os.read(fd, self.READ_SIZE) if fd is not None else port.read(self.READ_SIZE)
        except BlockingIOError:  # nothing after all
            return self._next_read(now)
        except (OSError, serial.SerialException) as exc:
            self._lose(exc)
            return None, now  # one try to reopen at once; the backoff after that
        if not data:
            if fd is None:  # nothing has arrived yet
                return self._next_read(now)
            # readable with nothing to read: the device is gone (as pyserial sees it)
            self._lose(serial.SerialException("the port reports data but returned none (device disconnected?)"))
            return None, now
        if self.raw_sink is not None:
            self.raw_sink(data)
        self._deliver(data, now, sink)
        return self._next_read(now)

    def _next_read(self, now: float) -> PollWait:
        """What to wait for before the next read: the port's descriptor, else (Windows) the next interval."""
        return (self._fd, None) if self._fd is not None else (None, now + self.READ_INTERVAL)

    def close(self) -> None:
        port, self._port, self._fd = self._port, None, None
        self.link.down()
        if port is not None:
            with contextlib.suppress(serial.SerialException, OSError):  # the device is gone: nothing to release
                port.close()

    def status(self) -> dict:
        parser_stats = self._parser.stats()
        return {
            **live_status(self.flow, self.link),
            "port": self.path,
            "baud": self.baud,
            "protocol": parser_stats.get("detected", self.protocol) or None,
            "frames_good": parser_stats["frames_good"],
            "frames_bad": parser_stats["frames_bad"],
            "parser": parser_stats,
            "time": self._guard.stats(),
        }

    # -- port handling -------------------------------------------------------------------
    def _open(self) -> bool:
        """Try to open the port, non-blocking (False: it failed, and the link counts the failure)."""
        self.link.attempt()
        try:
            port = open_port(self.path, self.baud, self.parity, self.READ_TIMEOUT)
        except PortOpenError as exc:
            self.link.fail(str(exc))
            return False
        self._port = port
        try:
            self._fd = fd = port.fileno()
        except (AttributeError, io.UnsupportedOperation):  # pyserial on Windows: no descriptor to select on
            self._fd = None
            port.timeout = 0  # read() returns at once with what has arrived
        else:
            os.set_blocking(fd, False)
        if self.link.up():  # a reopen after a loss: start the stream afresh
            self._parser.reset()
            self._clock.reset()
            self._guard.rebase_next()
        return True

    def _lose(self, exc: Exception) -> None:
        self.link.fail(f"{self.path} lost: {exc}")
        self.close()

    # -- samples -------------------------------------------------------------------------
    def _deliver(self, data: bytes, t_host: float, sink: Sink) -> None:
        if self._last_bytes_at is not None and t_host - self._last_bytes_at > self.SILENCE_RESET:
            self._clock.reset()
        self._last_bytes_at = t_host
        samples = self._parser.feed(data, t_host)
        if not samples:
            return
        if self._parser.has_device_time:
            times = [s.t for s in samples]
        else:
            times = self._clock.stamp(len(samples), t_host)
        guard = self._guard
        deliver = self.flow.deliver
        for s, t_raw in zip(samples, times):
            t = guard.check(t_raw)
            if t is None:
                continue
            if t != s.t:
                s = Sample(t, s.gyr, s.acc, s.mag)
            deliver(s, sink)
        self.flow.tick(t_host)


_PROTOCOL_OPTIONS = PROTOCOLS["auto"].options  # every option of any protocol

#: The options of ``serial://`` URLs (see ``open_url``): the port's, then the protocols'.
URL_OPTIONS = (
    Option("baud", Number(at_least=1, integer=True)),
    Option("parity", Choice(PARITIES, aliases={"none": "N", "even": "E", "odd": "O", "mark": "M", "space": "S"})),
    Option("protocol", Choice(PROTOCOLS)),
    Option("rate", Number(above=0.0), keyword="rate_hz"),
    *(Option(name, TEXT) for name in _PROTOCOL_OPTIONS),
)


def open_url(url: SourceUrl) -> SerialSource:
    """``serial:///dev/ttyUSB0?baud=115200&parity=N&protocol=auto&rate=200&mag_scale=0.15``.

    The target is the port's path, percent-decoded (``serial:///dev/serial/by-id/usb-...``,
    ``serial://COM3``). ``baud`` an integer >= 1 (default 115200); ``parity`` N, E, O, M, S or
    none/even/odd/mark/space; ``protocol`` a name of ``drivers.protocols.PROTOCOLS`` (default
    auto); ``rate`` the nominal sample rate, Hz (the host clock of protocols without device
    time). Any option of a protocol (``mag_scale``, ``columns``, ...) goes to its parser, which
    checks it: an option the chosen protocol does not take, or a bad value, is a SourceUrlError.
    """
    path = url.require_target("no port path, e.g. serial:///dev/ttyUSB0")
    options = url.options(URL_OPTIONS)
    protocol_options = {name: options.pop(name) for name in _PROTOCOL_OPTIONS if name in options}
    try:
        make_parser(options.get("protocol", "auto"), **protocol_options)
    except (TypeError, ValueError) as exc:
        raise url.error(str(exc)) from None
    return SerialSource(path, **options, **protocol_options)
