"""The suite runs against the installed distribution, and the distribution is one package, imutrack."""

from __future__ import annotations

import importlib.metadata
import json
import subprocess
import sys
from pathlib import Path, PurePosixPath

import pytest

import imutrack
from support import IMUTRACK

#: The checkout: the folder that is the package imutrack (pyproject's package-dir).
CHECKOUT = Path(__file__).resolve().parents[1]
#: The installed distribution. Not importlib.metadata.distribution("imutrack"): ``python -m pytest``
#: puts the working directory on sys.path, and in the checkout that finds the build's imutrack.egg-info.
DISTRIBUTION = next(importlib.metadata.distributions(
    name="imutrack", path=[p for p in sys.path if p and Path(p).resolve() != CHECKOUT]))


def _editable() -> bool:
    """Whether imutrack is installed editable (PEP 610 direct_url.json)."""
    direct_url = DISTRIBUTION.read_text("direct_url.json")
    return bool(direct_url and json.loads(direct_url).get("dir_info", {}).get("editable"))


installed_only = pytest.mark.skipif(
    _editable(), reason="imutrack is installed editable: its files are the checkout's, not an installed copy"
)


def _installed_files() -> list[PurePosixPath]:
    """The distribution's files (RECORD) inside site-packages (the console script lives outside, under ../)."""
    return [PurePosixPath(f) for f in DISTRIBUTION.files or () if not str(f).startswith("..")]


@installed_only
def test_imutrack_is_imported_from_the_installed_distribution():
    installed = Path(str(DISTRIBUTION.locate_file("imutrack/__init__.py"))).resolve()
    assert Path(imutrack.__file__).resolve() == installed
    assert installed != CHECKOUT / "__init__.py", "the checkout is imported, not the installed package"


@installed_only
def test_the_distribution_has_one_top_level_package():
    top = {f.parts[0] for f in _installed_files() if not f.parts[0].endswith(".dist-info")}
    assert top == {"imutrack"}
    assert (DISTRIBUTION.read_text("top_level.txt") or "").split() == ["imutrack"]


@installed_only
def test_every_package_folder_of_the_checkout_is_installed():
    """Every folder below the checkout that has an __init__.py (and whose parents have one) is a
    subpackage in the distribution: pyproject's explicit ``packages`` list misses none."""
    in_checkout = set()
    folders = [CHECKOUT]
    while folders:
        folder = folders.pop()
        in_checkout.add(".".join(("imutrack", *folder.relative_to(CHECKOUT).parts)))
        folders += [child for child in folder.iterdir() if (child / "__init__.py").is_file()]
    installed = {".".join(f.parts[:-1]) for f in _installed_files() if f.name == "__init__.py"}
    assert in_checkout == installed
    assert len(installed) > 5


@pytest.mark.parametrize("folder", ["tmp", "checkout"])
def test_imutrack_orientation_imports_from_any_folder(folder, tmp_path):
    cwd = tmp_path if folder == "tmp" else CHECKOUT
    done = subprocess.run(
        [sys.executable, "-c", "import imutrack, imutrack.orientation; print(imutrack.__file__)"],
        cwd=cwd, capture_output=True, text=True, timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert Path(done.stdout.strip()).resolve() == Path(imutrack.__file__).resolve()


def test_the_command_prints_the_package_version():
    done = subprocess.run([IMUTRACK, "--version"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["imutrack", imutrack.__version__]
