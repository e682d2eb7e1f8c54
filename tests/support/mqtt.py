"""A real mosquitto broker for the tests, and its command-line clients.

``Mosquitto(directory)`` writes a configuration file into ``directory`` (a listener on
127.0.0.1 at a free port, no persistence; optionally a password file or TLS) and runs
``mosquitto -c FILE``; ``stop()`` ends it, ``start()`` runs it again on the same port (a broker
restart). ``MOSQUITTO`` is the broker's path (None when it is not installed: the tests that
need it are skipped, saying so); ``subscriber(...)`` runs a plain ``mosquitto_sub``.
"""

from __future__ import annotations

import getpass
import json
import shutil
import signal
import socket
import subprocess
import threading
from pathlib import Path

from . import TIMEOUT, wait_for

MOSQUITTO = shutil.which("mosquitto") or next(
    (str(p) for p in (Path("/usr/sbin/mosquitto"), Path("/usr/local/sbin/mosquitto")) if p.exists()), None)
MOSQUITTO_SUB = shutil.which("mosquitto_sub")
MOSQUITTO_PUB = shutil.which("mosquitto_pub")
MOSQUITTO_PASSWD = shutil.which("mosquitto_passwd")
OPENSSL = shutil.which("openssl")
#: Why the MQTT tests cannot run here, or None.
MISSING = (None if MOSQUITTO and MOSQUITTO_SUB and MOSQUITTO_PUB else
           "the mosquitto broker and its clients are not installed (apt-get install mosquitto mosquitto-clients)")


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class Mosquitto:
    """A mosquitto on 127.0.0.1 (see the module docstring); ``users``: {name: password} (no anonymous
    clients then); ``tls``: (ca, cert, key) files of the listener."""

    def __init__(self, directory: Path, users: dict[str, str] | None = None,
                 tls: tuple[Path, Path, Path] | None = None) -> None:
        self.directory = Path(directory)
        self.port = free_port()
        self.log = self.directory / "mosquitto.log"
        # run as this user (mosquitto started by root would drop to the user mosquitto, who cannot read tmp_path)
        lines = [f"user {getpass.getuser()}", f"listener {self.port} 127.0.0.1", "persistence false",
                 f"log_dest file {self.log}",
                 "log_type error", "log_type warning", "log_type notice", "max_queued_messages 100000"]
        if users:
            password_file = self.directory / "passwords"
            password_file.write_text("")
            for user, password in users.items():
                subprocess.run([MOSQUITTO_PASSWD, "-b", str(password_file), user, password], check=True)
            password_file.chmod(0o600)
            lines += ["allow_anonymous false", f"password_file {password_file}"]
        else:
            lines.append("allow_anonymous true")
        if tls:
            ca, cert, key = tls
            lines += [f"cafile {ca}", f"certfile {cert}", f"keyfile {key}"]
        self.config = self.directory / "mosquitto.conf"
        self.config.write_text("\n".join(lines) + "\n")
        self.process: subprocess.Popen | None = None

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.port}"

    def start(self) -> Mosquitto:
        self.process = subprocess.Popen([MOSQUITTO, "-c", str(self.config)], stdout=subprocess.DEVNULL,
                                        stderr=subprocess.PIPE)

        def listening():
            if self.process.poll() is not None:
                raise AssertionError(f"mosquitto exited: {self.process.stderr.read().decode()} "
                                     f"{self.log.read_text() if self.log.exists() else ''}")
            with socket.socket() as sock:
                return sock.connect_ex(("127.0.0.1", self.port)) == 0

        wait_for(listening, "mosquitto to listen")
        return self

    def stop(self) -> None:
        process, self.process = self.process, None
        if process is not None and process.poll() is None:
            process.send_signal(signal.SIGTERM)
            try:
                process.wait(TIMEOUT)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()

    def __enter__(self) -> Mosquitto:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


class Subscriber:
    """A plain ``mosquitto_sub -v`` on a topic filter, collecting (topic, payload text) in a thread."""

    def __init__(self, broker: Mosquitto, topic_filter: str, *extra: str) -> None:
        self.messages: list[tuple[str, str]] = []
        self.process = subprocess.Popen(
            [MOSQUITTO_SUB, "-h", "127.0.0.1", "-p", str(broker.port), "-t", topic_filter, "-v", "-q", "1", *extra],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        for line in self.process.stdout:
            topic, _, payload = line.rstrip("\n").partition(" ")
            self.messages.append((topic, payload))

    def documents(self, topic: str) -> list[dict]:
        """The JSON payloads received on ``topic``, in order."""
        return [json.loads(payload) for t, payload in list(self.messages) if t == topic]

    def wait(self, topic: str, accept=lambda document: True, what: str = "a message", timeout: float = TIMEOUT) -> dict:
        """The first JSON document on ``topic`` that ``accept`` takes (waiting for it)."""
        def found():
            return next((d for d in self.documents(topic) if accept(d)), None)
        return wait_for(found, what, timeout=timeout)

    def close(self) -> None:
        self.process.terminate()
        try:
            self.process.wait(TIMEOUT)
        except subprocess.TimeoutExpired:
            self.process.kill()
        self._thread.join(TIMEOUT)

    def __enter__(self) -> Subscriber:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def publish(broker: Mosquitto, topic: str, payload: bytes | str, *extra: str) -> None:
    """One message with a plain ``mosquitto_pub`` (its payload from stdin, bytes as given)."""
    data = payload.encode() if isinstance(payload, str) else payload
    subprocess.run([MOSQUITTO_PUB, "-h", "127.0.0.1", "-p", str(broker.port), "-t", topic, "-s", *extra],
                   input=data, check=True, timeout=TIMEOUT)


def make_tls_files(directory: Path) -> tuple[Path, Path, Path]:
    """A CA and a server certificate for 127.0.0.1 signed by it (openssl): (ca, cert, key) PEM files."""
    d = Path(directory)
    ca_key, ca, key, csr, cert = d / "ca.key", d / "ca.pem", d / "server.key", d / "server.csr", d / "server.pem"
    ext = d / "san.ext"
    ext.write_text("subjectAltName=IP:127.0.0.1\n")
    run = [OPENSSL]
    for args in (
        ["req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", ca_key, "-out", ca, "-days", "2",
         "-subj", "/CN=imutrack test CA"],
        ["req", "-newkey", "rsa:2048", "-nodes", "-keyout", key, "-out", csr, "-subj", "/CN=127.0.0.1"],
        ["x509", "-req", "-in", csr, "-CA", ca, "-CAkey", ca_key, "-CAcreateserial", "-out", cert, "-days", "2",
         "-extfile", ext],
    ):
        subprocess.run([*run, *map(str, args)], check=True, capture_output=True, timeout=60)
    return ca, cert, key

