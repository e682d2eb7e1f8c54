"""SerialSource over real pseudo-terminals (no mocks), and serial:// URL parsing."""

import contextlib
import os
import tty

import pytest

from imutrack.drivers import open_source
from imutrack.drivers.protocols import encoder
from imutrack.drivers.serial_source import PortOpenError, SerialSource, open_port
from imutrack.orientation.sample import Sample, Vec3
from support import Running, url_problem, wait_for


class Pty:
    """A pseudo-terminal pair; the slave's path is a real serial device for pyserial."""

    def __init__(self):
        self.master, self.slave = os.openpty()
        tty.setraw(self.master)
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)

    def write(self, data):
        os.write(self.master, data)

    def close(self):
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)


@pytest.fixture
def pty_pair():
    p = Pty()
    yield p
    p.close()


def imu_lines(start, n, gx=0.25):
    enc = encoder("imutrack")
    return b"".join(enc(Sample(start + 0.01 * k, Vec3(gx, -0.5, 1.0), Vec3(0.0, 0.0, 9.81))) for k in range(n))


def test_bytes_written_to_the_pty_arrive_as_samples(pty_pair):
    with Running(SerialSource(pty_pair.path, protocol="imutrack")) as run:
        # the port is flushed when it opens: keep writing until samples arrive
        wait_for(lambda: len(run.samples) >= 20, pump=lambda: pty_pair.write(imu_lines(1.0, 10)))
        s = run.samples[0]
        assert s.gyr == (0.25, -0.5, 1.0) and s.acc == (0.0, 0.0, 9.81)
        st = run.source.status()
        assert st["connected"] and st["live"] and st["protocol"] == "imutrack"
        assert st["frames_good"] >= 20 and st["port"] == pty_pair.path
        assert all(b.t > a.t for a, b in zip(run.samples, run.samples[1:]))  # the guard's work
        assert run.source.sensors == frozenset({"gyr", "acc"})
        wait_for(lambda: run.source.status()["rate_hz"] > 0, pump=lambda: pty_pair.write(imu_lines(2.0, 10)))


def test_auto_detects_witmotion_and_host_clock_stamps_it(pty_pair):
    enc = encoder("witmotion")
    period = b"".join(enc(Sample(0.0, Vec3(0.1 * k, 0, 0), Vec3(0, 0, 9.8))) for k in range(5))
    with Running(SerialSource(pty_pair.path, rate_hz=100.0)) as run:
        wait_for(lambda: len(run.samples) >= 10, pump=lambda: pty_pair.write(period))
        st = run.source.status()
        assert st["protocol"] == "witmotion"
        assert all(b.t > a.t for a, b in zip(run.samples, run.samples[1:]))


def test_refused_samples_are_counted_as_drops(pty_pair):
    with Running(SerialSource(pty_pair.path, protocol="imutrack"), accept=False) as run:
        wait_for(lambda: len(run.samples) >= 5, pump=lambda: pty_pair.write(imu_lines(1.0, 5)))
        wait_for(lambda: run.source.status()["drops"] == len(run.samples))


def test_closing_the_master_disconnects_and_reconnect_attempts_are_counted():
    p = Pty()
    try:
        with Running(SerialSource(p.path, protocol="imutrack")) as run:
            wait_for(lambda: len(run.samples) >= 5, pump=lambda: p.write(imu_lines(1.0, 5)))
            p.close()  # like pulling the USB cable
            wait_for(lambda: not run.source.status()["connected"])
            wait_for(lambda: run.source.status()["reconnect_attempts"] >= 2)
            st = run.source.status()
            assert not st["live"] and st["reconnects"] == 0 and p.path in st["last_error"]
    finally:
        p.close()


def test_replug_through_a_by_id_style_symlink_resumes(tmp_path):
    link = tmp_path / "usb-imutrack_test-if00-port0"
    first, second = Pty(), None
    try:
        os.symlink(first.path, link)
        with Running(SerialSource(str(link), protocol="imutrack")) as run:
            wait_for(lambda: len(run.samples) >= 5, pump=lambda: first.write(imu_lines(1.0, 5, gx=1.0)))
            first.close()
            wait_for(lambda: not run.source.status()["connected"])
            second = Pty()  # the device comes back under another node; udev re-points the link
            tmp = tmp_path / "tmp-link"
            os.symlink(second.path, tmp)
            os.replace(tmp, link)
            wait_for(lambda: any(s.gyr.x == 2.0 for s in run.samples),
                     pump=lambda: second.write(imu_lines(100.0, 5, gx=2.0)))
            st = run.source.status()
            assert st["connected"] and st["reconnects"] == 1
            assert all(b.t > a.t for a, b in zip(run.samples, run.samples[1:]))
            # the time base continues: no jump of the device clock (1 s -> 100 s) reaches the sink
            assert max(b.t - a.t for a, b in zip(run.samples, run.samples[1:])) < 1.0
    finally:
        first.close()
        if second is not None:
            second.close()


def test_second_exclusive_open_fails_with_a_clear_error(pty_pair):
    holder = open_port(pty_pair.path)
    try:
        with pytest.raises(PortOpenError, match="busy"):
            open_port(pty_pair.path)
        with Running(SerialSource(pty_pair.path, protocol="imutrack")) as run:
            wait_for(lambda: run.source.status()["last_error"] is not None)
            st = run.source.status()
            assert not st["connected"] and "busy" in st["last_error"]
    finally:
        holder.close()


def test_missing_port_is_reported_and_run_stops_promptly(tmp_path):
    source = SerialSource(str(tmp_path / "ttyUSB9"), protocol="imutrack")
    with Running(source):
        wait_for(lambda: source.status()["last_error"] is not None)
    assert "does not exist" in source.status()["last_error"]


def test_constructor_rejects_bad_settings():
    with pytest.raises(ValueError, match="baud"):
        SerialSource("/dev/null", baud=0)
    with pytest.raises(ValueError, match="parity"):
        SerialSource("/dev/null", parity="X")
    with pytest.raises(ValueError, match="takes no option"):
        SerialSource("/dev/null", protocol="vectornav", columns="gx,gy,gz")


# -- serial:// URLs ------------------------------------------------------------------------

def test_url_with_protocol_options():
    source = open_source("serial:///dev/ttyUSB0?baud=9600&protocol=witmotion&mag_scale=0.15&rate=200")
    assert isinstance(source, SerialSource) and source.path == "/dev/ttyUSB0"
    assert (source.baud, source.parity, source.protocol, source.nominal_rate_hz) == (9600, "N", "witmotion", 200.0)
    assert source._parser._mag_scale == 0.15  # the protocol option reached the parser


def test_url_by_id_path_text_columns_and_parity_names():
    url = ("serial:///dev/serial/by-id/usb-Silicon_Labs_CP2102_USB_to_UART-if00-port0"
           "?protocol=text&columns=t,ax,ay,az,gx,gy,gz&gyro=deg/s&parity=even")
    source = open_source(url)
    assert source.path == "/dev/serial/by-id/usb-Silicon_Labs_CP2102_USB_to_UART-if00-port0"
    assert source.parity == "E" and source.protocol == "text"
    assert open_source("serial://COM3?parity=o").path == "COM3" and open_source("serial://COM3?parity=o").parity == "O"
    assert open_source("serial:///dev/tty%20odd").path == "/dev/tty odd"  # percent-decoded


@pytest.mark.parametrize("url, message", [
    ("serial://?baud=9600", "no port path"),
    ("serial:///dev/x?baud=fast", "baud must be an integer >= 1, got 'fast'"),
    ("serial:///dev/x?baud=0", "baud must be an integer >= 1, got '0'"),
    ("serial:///dev/x?parity=Q", "parity must be one of N, E, O, M, S, none, even, odd, mark, space"),
    ("serial:///dev/x?rate=-1", "rate must be a number > 0"),
    ("serial:///dev/x?protocol=nmea", "protocol must be one of xsens, witmotion"),
    ("serial:///dev/x?protocol=vectornav&mag_scale=1", "takes no option 'mag_scale'"),
    ("serial:///dev/x?protocol=text", "column map"),
    ("serial:///dev/x?protocol=witmotion&mag_scale=abc", "mag_scale"),
    ("serial:///dev/x?baud=1&baud=2", "option 'baud' given twice"),
    ("serial:///dev/x?colour=red", "unknown option 'colour' (valid: baud, parity, protocol, rate, "),
])
def test_url_errors_are_clear(url, message):
    assert message in url_problem(url)
