"""Source URLs: ``SCHEME:[//]TARGET[?KEY=VALUE&...]``, split once and read by one set of rules.

``SourceUrl.parse(text)`` splits a URL (surrounding white space ignored) into

* ``scheme``: the text before the first ``:`` (lower case), or the whole text before ``?``
  when there is no ``:`` (``sim``, ``sim?rate=100``);
* ``target``: what follows the scheme (and an optional ``//``) up to ``?``,
  percent-decoded: a file (``replay:/data/run%201.csv``), a port (``serial:///dev/ttyUSB0``,
  ``serial://COM3``), a phone's ``HOST[:PORT]`` (``host_port``), a broker's
  ``[USER[:PASSWORD]@]HOST[:PORT]/TOPIC`` (``endpoint``), a motion profile (``sim:coning``);
* ``query``: the ``KEY=VALUE`` pairs (percent-decoded), in order.

A scheme's handler declares its options, each an ``Option(name, kind, keyword)``, and reads
them with ``SourceUrl.options(declared)``; the rules are the same for every scheme:

* an option given twice is an error;
* an option that is not declared is an error naming the valid ones;
* every value is checked by its kind: ``BOOLEAN`` (true/false, 1/0, yes/no, on/off, any
  case), ``Number`` (finite, an optional range, optionally an integer or a word such as
  ``max``), ``Choice`` (one of some names, any case), ``NameList`` (comma-separated names),
  ``TEXT`` (as given);
* options not given are left out of the result (the source's defaults apply).

Every error is an ``imutrack.errors.SourceUrlError`` that starts with the URL in quotes,
``'sim?rate=fast': rate must be a number > 0, got 'fast'``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, replace
from typing import Protocol
from urllib.parse import parse_qsl, unquote, urlsplit

from imutrack.errors import SourceUrlError

__all__ = ["SourceUrl", "Endpoint", "Option", "Kind", "BOOLEAN", "TEXT", "Number", "Choice", "NameList"]


class Kind(Protocol):
    """How an option's value is read: ``kind(text)`` is the value or raises ValueError."""

    @property
    def expected(self) -> str:
        """What a good value looks like, as the end of "KEY must be ...", e.g. "a number > 0"."""
        ...

    def __call__(self, text: str) -> object: ...


@dataclass(frozen=True)
class _Boolean:
    expected: str = "true or false (or 1/0, yes/no, on/off)"

    def __call__(self, text: str) -> bool:
        word = text.strip().lower()
        if word in ("true", "1", "yes", "on"):
            return True
        if word in ("false", "0", "no", "off"):
            return False
        raise ValueError(text)


@dataclass(frozen=True)
class _Text:
    expected: str = "text"

    def __call__(self, text: str) -> str:
        return text


#: A boolean option: true/false, 1/0, yes/no, on/off, in any case.
BOOLEAN = _Boolean()
#: An option passed on as given (checked by whoever takes it).
TEXT = _Text()


@dataclass(frozen=True)
class Number:
    """A finite number, > ``above`` / >= ``at_least`` / <= ``at_most`` when given; ``integer``
    for an int; ``words`` accepted as themselves (lower case), e.g. ``("max",)``."""

    above: float | None = None
    at_least: float | None = None
    at_most: float | None = None
    integer: bool = False
    words: tuple[str, ...] = ()

    @property
    def expected(self) -> str:
        text = "an integer" if self.integer else "a number"
        if self.at_least is not None and self.at_most is not None:
            text += f" in {self.at_least:g}..{self.at_most:g}"
        else:
            bounds = [f"{sign} {bound:g}" for sign, bound in ((">", self.above), (">=", self.at_least),
                                                              ("<=", self.at_most)) if bound is not None]
            if bounds:
                text += " " + " and ".join(bounds)
        return text + "".join(f" or {word!r}" for word in self.words)

    def __call__(self, text: str) -> float | int | str:
        word = text.strip().lower()
        if word in self.words:
            return word
        value = int(text) if self.integer else float(text)  # ValueError when it is not one
        if not (math.isfinite(value)
                and (self.above is None or value > self.above)
                and (self.at_least is None or value >= self.at_least)
                and (self.at_most is None or value <= self.at_most)):
            raise ValueError(text)
        return value


class Choice:
    """One of ``names`` (matched in any case, the value is the name as declared); ``aliases``
    maps other accepted words to a name."""

    __slots__ = ("names", "aliases")

    def __init__(self, names: Iterable[str], aliases: Mapping[str, str] | None = None) -> None:
        self.names = tuple(names)
        self.aliases = dict(aliases or {})

    @property
    def expected(self) -> str:
        return "one of " + ", ".join([*self.names, *self.aliases])

    def __call__(self, text: str) -> str:
        word = text.strip().lower()
        for name in self.names:
            if word == name.lower():
                return name
        for alias, name in self.aliases.items():
            if word == alias.lower():
                return name
        raise ValueError(text)


@dataclass(frozen=True)
class NameList:
    """Comma-separated names (white space around each ignored), as a tuple.

    ``count``: exactly this many; ``allowed``: each one of these; ``required``: these among
    them; ``forbidden``: characters no name may contain; ``none``: the word ``none`` gives None.
    ``what`` describes the names in messages.
    """

    what: str = "names"
    count: int | None = None
    allowed: tuple[str, ...] | None = None
    required: tuple[str, ...] = ()
    forbidden: str = ""
    none: bool = False

    @property
    def expected(self) -> str:
        text = f"{self.count} comma-separated {self.what}" if self.count else f"comma-separated {self.what}"
        if self.allowed is not None:
            text += " from " + ", ".join(self.allowed)
        if self.required:
            text += " including " + ", ".join(self.required)
        if self.forbidden:
            text += " without " + " ".join(self.forbidden)
        return text + (" (or none)" if self.none else "")

    def __call__(self, text: str) -> tuple[str, ...] | None:
        if self.none and text.strip().lower() == "none":
            return None
        names = tuple(name.strip() for name in text.split(","))
        if (not all(names)
                or (self.count is not None and len(names) != self.count)
                or (self.allowed is not None and not set(names) <= set(self.allowed))
                or not set(self.required) <= set(names)
                or any(c in name for name in names for c in self.forbidden)):
            raise ValueError(text)
        return names


@dataclass(frozen=True)
class Option:
    """One query option of a scheme: its ``name`` in the URL, its ``kind``, and the
    ``keyword`` argument it becomes (the name when not given)."""

    name: str
    kind: Kind
    keyword: str | None = None


@dataclass(frozen=True)
class SourceUrl:
    """A source URL split into scheme, target and query (see the module docstring)."""

    text: str
    scheme: str
    target: str
    query: tuple[tuple[str, str], ...]

    @classmethod
    def parse(cls, text: str) -> SourceUrl:
        text = text.strip()
        head, _, query = text.partition("?")
        scheme, _, target = head.partition(":")
        if target.startswith("//"):
            target = target[2:]
        return cls(text, scheme.lower(), unquote(target), tuple(parse_qsl(query, keep_blank_values=True)))

    def error(self, problem: str) -> SourceUrlError:
        """The error to raise for ``problem`` with this URL."""
        return SourceUrlError(f"{self.text!r}: {problem}")

    def options(self, declared: Iterable[Option]) -> dict:
        """``{keyword: value}`` of the options given, read by the rules of the module docstring."""
        by_name = {option.name: option for option in declared}
        seen: set[str] = set()
        for key, _ in self.query:
            if key in seen:
                raise self.error(f"option {key!r} given twice")
            seen.add(key)
        unknown = [key for key, _ in self.query if key not in by_name]
        if unknown:
            valid = ", ".join(by_name) or "none"
            raise self.error(f"unknown option {', '.join(map(repr, unknown))} (valid: {valid})")
        values = {}
        for key, raw in self.query:
            option = by_name[key]
            try:
                value = option.kind(raw)
            except ValueError:
                raise self.error(f"{key} must be {option.kind.expected}, got {raw!r}") from None
            values[option.keyword or key] = value
        return values

    def take(self, name: str) -> tuple[SourceUrl, str | None]:
        """(this URL without option ``name``, its value or None): for an option that the
        registry handles for every scheme (``calibration``). Given twice is an error; given
        empty is an error too."""
        values = [value for key, value in self.query if key == name]
        if len(values) > 1:
            raise self.error(f"option {name!r} given twice")
        if values and not values[0]:
            raise self.error(f"{name} must name a file, got ''")
        rest = tuple((key, value) for key, value in self.query if key != name)
        return replace(self, query=rest), (values[0] if values else None)

    def require_target(self, problem: str) -> str:
        """The target, which must not be empty (``problem`` says so, with an example)."""
        if not self.target:
            raise self.error(problem)
        return self.target

    def no_target(self, problem: str) -> None:
        """Check that the URL names no target (``problem`` says why it must not)."""
        if self.target:
            raise self.error(problem)

    def host_port(self, default_port: int) -> tuple[str, int]:
        """``(host, port)`` of a ``HOST[:PORT]`` target (an IPv6 address in brackets), port default_port."""
        example = f"e.g. {self.scheme}://192.168.1.20:{default_port}"
        parts = urlsplit("//" + self.target)
        if parts.path not in ("", "/"):
            raise self.error(f"the target is HOST[:PORT], {example}")
        return self._split_host_port(parts, default_port, example)

    def endpoint(self, default_port: int, example: str) -> Endpoint:
        """The ``[USER[:PASSWORD]@]HOST[:PORT][/PATH]`` target of a network URL (``mqtt://u:p@broker:1883/lab/+``),
        split before percent-decoding, so that an encoded ``@``, ``:`` or ``/`` in the user or password
        stays theirs; ``#`` and ``+`` are literal (the path may be an MQTT topic filter). ``example``
        completes the errors ("e.g. ...")."""
        head = self.text.partition("?")[0].partition(":")[2]
        head = head[2:] if head.startswith("//") else head
        authority, _, path = head.partition("/")
        userinfo, at, host_port = authority.rpartition("@")
        parts = urlsplit("//" + host_port)
        if parts.path or parts.query or parts.fragment:
            raise self.error(f"the address is HOST[:PORT], e.g. {example}")
        host, port = self._split_host_port(parts, default_port, f"e.g. {example}")
        user, colon, password = userinfo.partition(":")
        return Endpoint(host, port, unquote(path), unquote(user) if at else None,
                        unquote(password) if colon else None)

    def _split_host_port(self, parts, default_port: int, example: str) -> tuple[str, int]:
        """(host, port) of an already split ``//HOST[:PORT]``; errors end with ``example``."""
        if not parts.hostname:
            raise self.error(f"no address, {example}")
        try:
            port = parts.port
        except ValueError:
            port = 0
        if port == 0:
            raise self.error(f"the port must be an integer in 1..65535, {example}")
        return parts.hostname, default_port if port is None else port


@dataclass(frozen=True)
class Endpoint:
    """The parts of a ``[USER[:PASSWORD]@]HOST[:PORT][/PATH]`` target (SourceUrl.endpoint), each percent-decoded:
    ``path`` is what follows the first ``/`` after the address ("" when nothing does); ``username`` and
    ``password`` are None when the URL gives none."""

    host: str
    port: int
    path: str
    username: str | None = None
    password: str | None = None
