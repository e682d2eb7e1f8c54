"""A pseudo-terminal that looks like a serial IMU to whoever opens its far end.

``PtyDevice`` opens a pty pair in raw mode and keeps both ends; its ``path`` (the
slave, e.g. /dev/pts/7) can be opened by pyserial like a USB serial adapter. With
``link`` a symlink to that path is kept too, as udev keeps /dev/serial/by-id/...,
so a reader can be pointed at a name that survives a replug.

Writes go to the master end, non-blocking: when nobody drains the far end and the
kernel buffer fills, the bytes that do not fit are dropped and counted, as a UART
with no reader loses them. ``replug()`` closes the pair (the reader sees the same
error a USB unplug gives) and opens a new one behind the same link.
"""

from __future__ import annotations

import errno
import os
import tty

__all__ = ["PtyDevice"]


class PtyDevice:
    """A raw pty pair; write() feeds the device side. Use as a context manager."""

    def __init__(self, link: str | None = None) -> None:
        self.link = link
        self.bytes_written = 0
        self.bytes_dropped = 0
        self.replugs = 0
        self._master = self._slave = -1
        self._open()

    def _open(self) -> None:
        self._master, self._slave = os.openpty()
        try:
            tty.setraw(self._master)
            tty.setraw(self._slave)
            os.set_blocking(self._master, False)
            self.path = os.ttyname(self._slave)
            if self.link:
                temporary = f"{self.link}.{os.getpid()}.tmp"
                os.symlink(self.path, temporary)
                os.replace(temporary, self.link)  # atomic re-point, like udev
        except OSError:
            self._close()
            raise

    def _close(self) -> None:
        for fd in (self._master, self._slave):
            if fd >= 0:
                os.close(fd)
        self._master = self._slave = -1

    @property
    def name(self) -> str:
        """The path a reader should open: the link if there is one, else the pty itself."""
        return self.link or self.path

    def write(self, data: bytes) -> int:
        """Write what fits now; returns bytes written, counts the rest as dropped."""
        if self._master < 0:
            self.bytes_dropped += len(data)
            return 0
        try:
            written = os.write(self._master, data)
        except BlockingIOError:
            written = 0
        except OSError as exc:  # EIO: no open slave end
            if exc.errno != errno.EIO:
                raise
            written = 0
        self.bytes_written += written
        self.bytes_dropped += len(data) - written
        return written

    def unplug(self) -> None:
        """Close both ends: an open reader gets the error of a USB unplug."""
        self._close()

    def replug(self) -> None:
        """Unplug, then appear again as a new pty (behind the same link, if any)."""
        self._close()
        self._open()
        self.replugs += 1

    def close(self) -> None:
        self._close()
        if self.link and os.path.islink(self.link):
            os.unlink(self.link)

    def __enter__(self) -> PtyDevice:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
