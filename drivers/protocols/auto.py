"""``protocol=auto``: recognise the protocol from the first bytes, then hand over to its parser.

The detector keeps the chunks it has been fed: after a chunk in which nothing was
recognised it holds at most the last ``LOOKAHEAD`` bytes (older bytes are dropped and
counted in ``bytes_skipped``, so boot noise of any length is passed over and memory
stays bounded). After every chunk it feeds the held bytes to a fresh trial parser of each
candidate protocol, in a fixed order (binary protocols with checksums first, the
generic text protocol last); the first one that decodes ``CONFIRM`` good frames wins.
The held chunks are then replayed into a parser of that protocol with their own
arrival times, so no byte (and no arrival time) is lost; from then on chunks go
straight to it.
"""

from __future__ import annotations

from collections.abc import Callable

from imutrack.orientation.sample import Sample

from .base import Parser

__all__ = ["AutoParser"]


class AutoParser(Parser):
    """Protocol detector over ``candidates`` (name -> parser factory, in order of trial)."""

    name = "auto"
    LOOKAHEAD = 512
    CONFIRM = 2

    def __init__(self, candidates: dict[str, Callable[[], Parser]]) -> None:
        super().__init__()
        self._candidates = dict(candidates)
        self._held: list[tuple[bytes, float]] = []
        self.parser: Parser | None = None

    @property
    def detected(self) -> str | None:
        """The recognised protocol's name, or None while still looking."""
        return None if self.parser is None else self.parser.name

    def feed(self, data: bytes, t_host: float) -> list[Sample]:
        if self.parser is not None:
            return self._follow(self.parser.feed(data, t_host))
        if data:
            self._held.append((bytes(data), t_host))
        look = b"".join(chunk for chunk, _ in self._held)
        for make in self._candidates.values():
            trial = make()
            trial.feed(look, t_host)
            if trial.frames_good >= self.CONFIRM:
                self.parser = parser = make()
                parser.bytes_skipped += self.bytes_skipped
                held, self._held = self._held, []
                return self._follow([s for chunk, t in held for s in parser.feed(chunk, t)])
        self._trim()
        return []

    def _follow(self, samples: list[Sample]) -> list[Sample]:
        """Take on the detected parser's ``sensors`` and ``has_device_time`` (a parser may add
        "mag" when the device first sends it); returns ``samples``."""
        parser = self.parser
        if parser is not None:
            self.sensors, self.has_device_time = parser.sensors, parser.has_device_time
        return samples

    def _trim(self) -> None:
        excess = sum(len(chunk) for chunk, _ in self._held) - self.LOOKAHEAD
        while excess > 0:
            chunk, t = self._held[0]
            if len(chunk) <= excess:
                self._held.pop(0)
                cut = len(chunk)
            else:
                self._held[0] = (chunk[excess:], t)
                cut = excess
            self.bytes_skipped += cut
            excess -= cut

    def reset(self) -> None:
        if self.parser is not None:
            self.parser.reset()
        else:
            self.bytes_skipped += sum(len(chunk) for chunk, _ in self._held)
            self._held = []

    def stats(self) -> dict:
        if self.parser is not None:
            return {**self.parser.stats(), "detected": self.parser.name}
        return {**super().stats(), "detected": None, "candidates": list(self._candidates)}
