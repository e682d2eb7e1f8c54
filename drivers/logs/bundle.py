"""Bundle: the files of one export, whether a folder, a zip archive or a single file.

Exports from phone apps are folders or zips of per-sensor CSVs, often inside one extra
top-level folder; members are found by their base name, case-insensitively.
"""

from __future__ import annotations

import zipfile
from pathlib import Path, PurePosixPath

from imutrack.errors import LogFormatError

__all__ = ["Bundle"]


class Bundle:
    """Read-only access to the members (relative POSIX paths) of a folder, zip or single file."""

    def __init__(self, path) -> None:
        self.path = Path(path)
        self._zip: zipfile.ZipFile | None = None
        if self.path.is_dir():
            self.members = sorted(p.relative_to(self.path).as_posix() for p in self.path.rglob("*") if p.is_file())
        elif zipfile.is_zipfile(self.path):
            try:
                self._zip = zipfile.ZipFile(self.path)
                self.members = sorted(n for n in self._zip.namelist() if not n.endswith("/"))
            except (zipfile.BadZipFile, OSError) as exc:
                raise LogFormatError(self.path, f"unreadable zip archive ({exc})") from None
        elif self.path.is_file():
            self.members = [self.path.name]
        else:
            raise LogFormatError(self.path, "no such file or folder")

    def find(self, basename: str) -> str | None:
        """The shallowest member whose base name is ``basename`` (any case), or None."""
        want = basename.lower()
        hits = [m for m in self.members if PurePosixPath(m).name.lower() == want]
        return min(hits, key=lambda m: (m.count("/"), m)) if hits else None

    def label(self, member: str) -> str:
        """How errors name a member: ``archive.zip:member`` or the member's file path."""
        if self._zip is not None:
            return f"{self.path}:{member}"
        return str(self.path / member) if self.path.is_dir() else str(self.path)

    def read_bytes(self, member: str) -> bytes:
        try:
            if self._zip is not None:
                return self._zip.read(member)
            return (self.path / member).read_bytes() if self.path.is_dir() else self.path.read_bytes()
        except (OSError, KeyError, zipfile.BadZipFile) as exc:
            raise LogFormatError(self.label(member), f"cannot read ({exc})") from None

    def read_head(self, member: str, size: int = 4096) -> str:
        """The first ``size`` bytes of a member as text (for recognising its format)."""
        try:
            if self._zip is not None:
                with self._zip.open(member) as f:
                    data = f.read(size)
            else:
                with open(self.path / member if self.path.is_dir() else self.path, "rb") as f:
                    data = f.read(size)
        except (OSError, KeyError, zipfile.BadZipFile) as exc:
            raise LogFormatError(self.label(member), f"cannot read ({exc})") from None
        return data.decode("utf-8-sig", "replace")

    def read_text(self, member: str) -> str:
        data = self.read_bytes(member)
        try:
            return data.decode("utf-8-sig")
        except UnicodeDecodeError as exc:
            raise LogFormatError(self.label(member), f"not UTF-8 text (byte {exc.start})") from None
