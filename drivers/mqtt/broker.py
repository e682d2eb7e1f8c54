"""Where an MQTT URL connects, and how: the broker's address, credentials, TLS and client identity.

    mqtt://[USER[:PASSWORD]@]HOST[:PORT]/TOPIC?OPTIONS     plain TCP, port 1883 by default
    mqtts://[USER[:PASSWORD]@]HOST[:PORT]/TOPIC?OPTIONS    TLS, port 8883 by default

Every MQTT URL (a source, ``--publish``, ``imutrack simulate --mqtt``) takes the connection
options ``CONNECTION_OPTIONS``:

* ``client_id``: the MQTT client identifier (1 to 64 letters, digits, ``_ . -``; default
  ``imutrack-HOSTNAME-PID``): it must differ between instances on one broker (the broker
  closes the older of two connections with one id), and also names the instance in
  ``--publish``'s status topics, so a service that restarts should keep its own;
* ``keepalive``: s, 5..3600 (default 15): a broker silent for 1.5 times this is taken as lost;
* ``ca``: a CA certificate file (PEM) to verify the broker with (mqtts; default: the
  system's trust store); ``cert``, ``key``: a client certificate and its key (PEM) for a
  broker that asks for one. The broker's certificate must name the host of the URL.

Credentials come from the URL (percent-encode ``@ : /`` in them) or, when the URL gives none,
from the environment: ``IMUTRACK_MQTT_USERNAME``, ``IMUTRACK_MQTT_PASSWORD`` (and
``IMUTRACK_MQTT_CA`` for ``ca``), which keeps a password out of process listings and
shell history. A password is never shown: ``Broker.url`` and every status omit it.
"""

from __future__ import annotations

import os
import re
import socket
from dataclasses import dataclass, field
from pathlib import Path

from ..url import TEXT, Number, Option, SourceUrl

__all__ = ["Broker", "CONNECTION_OPTIONS", "SCHEMES", "ENV_USERNAME", "ENV_PASSWORD", "ENV_CA", "broker_of"]

#: scheme -> (TLS, default port)
SCHEMES = {"mqtt": (False, 1883), "mqtts": (True, 8883)}
ENV_USERNAME = "IMUTRACK_MQTT_USERNAME"
ENV_PASSWORD = "IMUTRACK_MQTT_PASSWORD"
ENV_CA = "IMUTRACK_MQTT_CA"
_CLIENT_ID = re.compile(r"[A-Za-z0-9_.-]{1,64}")


@dataclass(frozen=True)
class _ClientId:
    expected: str = "1 to 64 letters, digits, _ . or -"

    def __call__(self, text: str) -> str:
        if not _CLIENT_ID.fullmatch(text):
            raise ValueError(text)
        return text


#: The options of every MQTT URL (see the module docstring).
CONNECTION_OPTIONS = (
    Option("client_id", _ClientId()),
    Option("keepalive", Number(at_least=5, at_most=3600)),
    Option("ca", TEXT),
    Option("cert", TEXT),
    Option("key", TEXT),
)
_CONNECTION_KEYS = tuple(option.keyword or option.name for option in CONNECTION_OPTIONS)


def default_client_id() -> str:
    """``imutrack-HOSTNAME-PID``, the host name cut to fit 64 characters and to the allowed ones."""
    host = re.sub(r"[^A-Za-z0-9_.-]", "-", socket.gethostname())[:40] or "host"
    return f"imutrack-{host}-{os.getpid()}"


@dataclass(frozen=True)
class Broker:
    """One broker connection's settings: address, TLS, credentials, keepalive (s) and client id."""

    host: str
    port: int
    tls: bool = False
    username: str | None = None
    password: str | None = field(default=None, repr=False)
    ca: str | None = None
    cert: str | None = None
    key: str | None = None
    keepalive: float = 15.0
    client_id: str | None = None

    @property
    def url(self) -> str:
        """``mqtt[s]://[USER@]HOST:PORT``: the broker as shown in statuses and messages (no password)."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        user = f"{self.username}@" if self.username else ""
        return f"{'mqtts' if self.tls else 'mqtt'}://{user}{host}:{self.port}"

    @property
    def key_of_connection(self) -> tuple:
        """What makes two URLs the same connection (one client per broker per process)."""
        return (self.tls, self.host.lower(), self.port)


def broker_of(url: SourceUrl, options: dict) -> tuple[Broker, str]:
    """(the Broker, the topic part of the URL) of an ``mqtt://`` or ``mqtts://`` URL; ``options`` are
    its parsed options, from which the connection options are taken (removed). SourceUrlError
    for a bad address or a TLS file that is missing."""
    tls, default_port = SCHEMES[url.scheme]
    endpoint = url.endpoint(default_port, f"{url.scheme}://192.168.1.10:{default_port}/lab/+/imu")
    given = {key: options.pop(key) for key in _CONNECTION_KEYS if key in options}
    username = endpoint.username or os.environ.get(ENV_USERNAME) or None
    password = endpoint.password if endpoint.password is not None else os.environ.get(ENV_PASSWORD)
    if password is not None and username is None:
        raise url.error("a password needs a user name: mqtt://USER:PASSWORD@HOST/... or " + ENV_USERNAME)
    ca = given.get("ca") or os.environ.get(ENV_CA) or None
    files = {"ca": ca, "cert": given.get("cert"), "key": given.get("key")}
    if not tls and any(files.values()):
        given_files = ", ".join(name for name, path in files.items() if path)
        raise url.error(f"{given_files} need TLS: use mqtts://")
    if bool(files["cert"]) != bool(files["key"]):
        raise url.error("a client certificate needs both cert=FILE and key=FILE")
    for name, path in files.items():
        if path and not Path(path).is_file():
            raise url.error(f"{name}={path}: no such file")
    broker = Broker(endpoint.host, endpoint.port, tls, username, password, files["ca"], files["cert"], files["key"],
                    float(given.get("keepalive", 15.0)), given.get("client_id"))
    return broker, endpoint.path
