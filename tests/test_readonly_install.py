"""The package works when its install directory is read-only (a site-packages install by another
user): numba's compiled kernels and the bound tables are cached elsewhere, never beside the code.

Root ignores file modes, so the copy of the package is made read-only the way a real mount is:
in a private mount namespace (``unshare -m``), bind-mounted read-only. Skipped where that is not
possible (not root, no unshare).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("planner", "commplan_study", "analysis")


def _can_mount_readonly(tmp: Path) -> bool:
    if os.geteuid() != 0 or shutil.which("unshare") is None:
        return False
    probe = tmp / "probe"
    probe.mkdir()
    r = subprocess.run(
        [
            "unshare",
            "-m",
            "sh",
            "-c",
            f"mount --bind {probe} {probe} && mount -o remount,bind,ro {probe} "
            f"&& ! touch {probe}/x 2>/dev/null",
        ],
        capture_output=True,
    )
    return r.returncode == 0


def test_trial_runs_from_a_read_only_install(tmp_path):
    if not _can_mount_readonly(tmp_path):
        pytest.skip("needs root and unshare to mount a read-only copy")
    site = tmp_path / "site"
    for p in PACKAGES:
        shutil.copytree(ROOT / p, site / p, ignore=shutil.ignore_patterns("__pycache__"))
    home = tmp_path / "home"
    home.mkdir()
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("NUMBA_CACHE_DIR", "PYTHONPATH", "COMMPLAN_CACHE")
    }
    # numba must find a cache of its own (the user's): NUMBA_CACHE_DIR and COMMPLAN_CACHE unset,
    # HOME new
    env.update(HOME=str(home), PYTHONPATH=str(site), PYTHONDONTWRITEBYTECODE="")
    out = tmp_path / "t.mcap"
    script = (
        f"mount --bind {site} {site} && mount -o remount,bind,ro {site} && "
        f"cd {tmp_path} && {sys.executable} -m commplan_study.cli trial --condition Silent "
        f"--seed 1 --max-steps 8 --out {out} --json"
    )
    r = subprocess.run(
        ["unshare", "-m", "sh", "-c", script], env=env, capture_output=True, text=True, timeout=900
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert json.loads(r.stdout)["steps"] == 8
    assert not list(site.rglob("__pycache__")) and not list(site.rglob("*.nbi"))
    assert list((home / ".cache").rglob("*.nbi")), "numba cached nothing in the user's cache"
