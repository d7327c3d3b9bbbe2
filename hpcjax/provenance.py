"""What produced a result: package versions and the git commit, recorded in every run's files.

Read from installed metadata (no package is imported), so it is cheap and works before JAX
starts.
"""
from __future__ import annotations

import functools
import importlib.metadata
import platform
import subprocess
from pathlib import Path

# distribution names, in the order `hpcjax --version` prints them
PACKAGES = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "flax", "optax", "orbax-checkpoint", "chex", "numpy")


def version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def versions() -> dict:
    return {"hpcjax": version("hpcjax"), **{d: version(d) for d in PACKAGES}, "python": platform.python_version()}


@functools.lru_cache(maxsize=1)
def git_commit() -> dict | None:
    """{commit, dirty} of the checkout the package runs from, or None outside a git checkout."""
    root = Path(__file__).resolve().parent.parent
    if not (root / ".git").exists():
        return None
    try:
        run = lambda *a: subprocess.run(["git", "-C", str(root), *a], capture_output=True, text=True, timeout=10)
        head = run("rev-parse", "HEAD")
        if head.returncode != 0:
            return None
        status = run("status", "--porcelain", "--untracked-files=no")
        return {"commit": head.stdout.strip(), "dirty": bool(status.stdout.strip())}
    except (OSError, subprocess.SubprocessError):
        return None


def record() -> dict:
    """The `provenance` entry of config.json, summary.json, reproduce.json and sweep.json."""
    git = git_commit()
    return {"versions": versions(), "git_commit": git and git["commit"], "git_dirty": git and git["dirty"]}


def version_text() -> str:
    v = versions()
    lines = [f"hpcjax {v.pop('hpcjax')}"]
    lines += [f"  {k:17s} {val if val is not None else 'not installed'}" for k, val in v.items()]
    git = git_commit()
    if git:
        lines.append(f"  {'git commit':17s} {git['commit']}{' (uncommitted changes)' if git['dirty'] else ''}")
    return "\n".join(lines)


class MJXVersionError(ImportError):
    """The installed mujoco and mujoco-mjx cannot work together."""


def mjx_mismatch(mujoco_version: str | None, mjx_version: str | None) -> str | None:
    """Why this mujoco / mujoco-mjx pair cannot work together, or None when it can.

    MJX reads the engine's model structs field by field, so it must come from the same release
    line (major.minor) as the C engine (mujoco 4.1 with mujoco-mjx 3.17 fails inside put_model)."""
    if mjx_version is None:
        return "mujoco-mjx is not installed; the MJX backend needs it: pip install -e . (or the lock file)"
    line = lambda v: tuple(v.split(".")[:2])
    if mujoco_version is None or line(mujoco_version) != line(mjx_version):
        return (f"mujoco {mujoco_version} and mujoco-mjx {mjx_version} are from different releases; MJX needs the "
                f"same release line as the engine. Fix: pip install \"mujoco=={mjx_version}\" "
                f"\"mujoco-mjx=={mjx_version}\", or install the tested set: pip install -e . -c requirements-lock.txt")
    return None
