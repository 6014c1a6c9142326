"""What produced a result record: the versions and the source it ran from (SPEC.md 10).

Seeded replies are bit-identical only on the same implementation (SPEC.md 6), so a record names
its server, client library (the protocol core) and numpy versions, Python's, and the git commit
of the source tree the server ran from, when it ran from one.
"""

from __future__ import annotations

import functools
import importlib.metadata
import platform
import subprocess
from pathlib import Path

import numpy as np


@functools.cache
def provenance() -> dict:
    """The record's provenance fields, computed once per process."""
    return {
        "server_version": importlib.metadata.version("rlbench-server"),
        "rlbench_version": importlib.metadata.version("rlbench"),
        "numpy_version": np.__version__,
        "python_version": platform.python_version(),
        "git_commit": _git_commit(Path(__file__).resolve().parent),
    }


def _git_commit(folder: Path) -> str | None:
    """The commit checked out at `folder`, with "-dirty" if its files differ; None outside a git checkout."""
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=folder, capture_output=True, text=True, timeout=10, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=folder,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("-dirty" if dirty else "")
