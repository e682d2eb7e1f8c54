"""The on-disk kernel cache never serves stale code (orientation/_kernel_cache.py).

Each test copies the installed package to a temporary folder and runs support/kernel_probe.py
there in a fresh interpreter, with the cache in a temporary $IMUTRACK_CACHE_DIR: a kernel's
numbers come from the code on disk, and an unchanged copy loads its kernels from the cache.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import imutrack
from imutrack.orientation._jit import ENABLED as NUMBA

pytestmark = pytest.mark.skipif(not NUMBA, reason="numba is not importable or IMUTRACK_NO_NUMBA is set")

PROBE = Path(__file__).with_name("support") / "kernel_probe.py"
#: s per probe: compiling the fusion kernel takes ~10 s on a quiet 2-core machine; it may be shared.
PROBE_TIMEOUT = 600

#: The line of orientation/integrate.py's exp_step that the edit changes (x half-angle halved).
EXP_STEP_LINE = "    hx = 0.5 * dt * gx\n"
EDITED_LINE = "    hx = 0.25 * dt * gx\n"


def copy_package(folder: Path) -> Path:
    """Copy the installed imutrack (its __init__.py, errors.py, the leaf orientation imports, and
    orientation/) to folder/imutrack; returns folder."""
    source = Path(imutrack.__file__).parent
    target = folder / "imutrack"
    target.mkdir(parents=True)
    for leaf in ("__init__.py", "errors.py"):
        shutil.copy2(source / leaf, target / leaf)
    shutil.copytree(source / "orientation", target / "orientation",
                    ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
    return folder


def probe(path: Path, cache: Path, package: str = "imutrack.orientation", *, integrate_only: bool = False,
          numba: bool = True) -> dict:
    """Run the probe in a fresh interpreter with ``path`` first on sys.path; its JSON result."""
    env = dict(os.environ, PYTHONPATH=str(path), IMUTRACK_CACHE_DIR=str(cache), PYTHONDONTWRITEBYTECODE="1",
               IMUTRACK_NO_NUMBA="0" if numba else "1")
    env.pop("NUMBA_CACHE_LOCATOR_CLASSES", None)
    command = [sys.executable, str(PROBE), package] + (["--integrate-only"] if integrate_only else [])
    done = subprocess.run(command, cwd=path, env=env, capture_output=True, text=True, timeout=PROBE_TIMEOUT)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert Path(result["package_file"]).is_relative_to(path), result["package_file"]
    for cache_path in result["cache_paths"]:
        assert Path(cache_path).is_relative_to(cache), cache_path
    return result


def edit_exp_step(folder: Path) -> None:
    integrate = folder / "imutrack" / "orientation" / "integrate.py"
    text = integrate.read_text()
    assert text.count(EXP_STEP_LINE) == 1
    integrate.write_text(text.replace(EXP_STEP_LINE, EDITED_LINE))


def test_editing_a_helper_recompiles_every_kernel_that_inlines_it(tmp_path):
    """exp_step (integrate.py) is compiled into integrate's kernels and into the fusion kernel (fusion/step.py):
    after an edit both give the edited code's numbers; an unchanged copy then loads them from the cache."""
    copy = copy_package(tmp_path / "copy")
    cache = tmp_path / "cache"

    first = probe(copy, cache)
    assert first["misses"] == 3 and first["hits"] == 0
    np.testing.assert_allclose(first["integrate_fixed"], first["streamed"], rtol=0, atol=1e-12)

    edit_exp_step(copy)
    second = probe(copy, cache)
    assert second["misses"] == 3 and second["hits"] == 0
    for name in ("integrate_fixed", "integrate_steps", "fuse"):
        assert np.max(np.abs(np.subtract(second[name], first[name]))) > 1e-3, name
    # The oracles of the edited source: its plain-Python integrator and its plain-Python fusion loop.
    np.testing.assert_allclose(second["integrate_fixed"], second["streamed"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(second["integrate_steps"], second["streamed"], rtol=0, atol=1e-12)
    python = probe(copy, cache, numba=False)
    np.testing.assert_allclose(second["fuse"], python["fuse"], rtol=0, atol=1e-9)

    third = probe(copy, cache)
    assert third["hits"] == 3 and third["misses"] == 0
    for name in ("integrate_fixed", "integrate_steps", "fuse"):
        assert third[name] == second[name], name
    assert not list(copy.rglob("*.nb[ic]")), "no cache entry beside the sources"


def test_copies_at_other_paths_or_under_other_names_share_no_entry(tmp_path):
    """The same sources at another path, or imported under another module name (orientation, the
    package's old name), compile their own entries; the first copy's entries survive them."""
    cache = tmp_path / "cache"
    a = copy_package(tmp_path / "a")
    b = copy_package(tmp_path / "b")
    runs = {
        "a": probe(a, cache, integrate_only=True),
        "b": probe(b, cache, integrate_only=True),
        "renamed": probe(a / "imutrack", cache, "orientation", integrate_only=True),
    }
    for name, run in runs.items():
        assert run["misses"] == 2 and run["hits"] == 0, name
        assert run["integrate_fixed"] == runs["a"]["integrate_fixed"], name
    paths = [set(run["cache_paths"]) for run in runs.values()]
    assert len(set().union(*paths)) == sum(len(p) for p in paths), "a cache folder shared by two copies"

    again = probe(a, cache, integrate_only=True)
    assert again["hits"] == 2 and again["misses"] == 0
    assert again["cache_paths"] == runs["a"]["cache_paths"]


def test_a_kernel_the_stamp_does_not_cover_gets_no_disk_cache():
    """A kernel outside orientation/ (its sources are not in the stamp) is compiled per process, never cached."""
    import numba

    from imutrack.orientation import _kernel_cache

    def double(x):
        return 2.0 * x

    dispatcher = numba.njit(double)
    assert not _kernel_cache.attach(dispatcher)
    assert dispatcher(2.0) == 4.0
    assert dispatcher.stats.cache_path is None


def test_numba_locator_override_means_no_disk_cache(tmp_path, monkeypatch):
    """NUMBA_CACHE_LOCATOR_CLASSES would replace the stamped locator: then no disk cache, rather than a stale one."""
    import numba
    from numba.core import config

    from imutrack.orientation import _kernel_cache, integrate

    monkeypatch.setenv("IMUTRACK_CACHE_DIR", str(tmp_path))
    cached = numba.njit(integrate._integrate_loop)
    assert _kernel_cache.attach(cached)
    assert Path(cached.stats.cache_path).is_relative_to(tmp_path / "numba")

    monkeypatch.setattr(config, "CACHE_LOCATOR_CLASSES", "InTreeCacheLocator")
    uncached = numba.njit(integrate._integrate_loop)
    assert not _kernel_cache.attach(uncached)
    assert uncached.stats.cache_path is None
