"""The sandbox every agent process runs in (bubblewrap), and the hardening of the processes that
hold a secret.

An agent is untrusted: it may read whatever its uid can read, write whatever it can write, kill
what it can signal and fork until the machine gives out. Under `rlbench run` and in every
leaderboard cell (its build step included) it therefore runs inside `bwrap` with

- new PID, IPC, network, UTS and cgroup namespaces: it sees no other process (the problem
  server, the runner, other cells), has no network and cannot signal anything outside;
- a filesystem of its own: read-only binds of the system (`/usr`, `/etc`, ...), the Python
  installation, its virtual environment and the editable projects installed in it, the folders
  the caller names, and nothing else; `/tmp` is a private tmpfs of `scratch_mb` (also `$HOME`);
  the only writable host folders are the ones the caller binds writable (a build's stage);
- an unprivileged uid with no capabilities. Run by root, bwrap itself sets up the namespaces
  and the agent drops to a uid of its own from a pool (`SANDBOX_UID_BASE` + slot, one slot per
  live sandbox), because in a user namespace root's kernel uid would stay 0 (owner of root's
  files, exempt from RLIMIT_NPROC). Run by anyone else, a user namespace maps uid 65534 inside
  to the caller's uid outside;
- resource limits applied inside (prlimit): address space per process, processes, CPU time,
  file size, no core files; the total memory of all its processes is watched from outside
  (`memory_use_mb`), since an address-space limit binds each process alone;
- `--die-with-parent` and a PID namespace: when its first process exits or the runner dies,
  the kernel kills every process it started.

It keeps only the descriptors it is handed (its protocol pipes and its log). The problem server
runs outside, holds the secret, and makes itself non-dumpable (`make_non_dumpable`), so even a
same-uid process cannot read its memory. `--no-sandbox` gives up everything above but that.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import functools
import importlib.metadata
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import unquote, urlparse

SANDBOX_UID_BASE = 3_000_000
"""The first uid of the pool root's sandboxes drop to; no account should own these uids."""
SANDBOX_UID_SLOTS = 1024
UNPRIVILEGED_UID = 65534
"""The uid an agent has inside a user namespace (nobody)."""
SYSTEM_PATHS = ("/usr", "/etc", "/bin", "/sbin", "/lib", "/lib32", "/lib64", "/libx32")
CPU_SLACK_S = 10
"""CPU seconds above the wall-clock limit before the kernel stops a process."""

_PR_SET_PDEATHSIG = 1
_PR_SET_DUMPABLE = 4


class SandboxUnavailable(RuntimeError):
    """bwrap is missing or cannot create the namespaces here; the message says which and why."""


class NotReadable(SandboxUnavailable):
    """Run by root, the agent is an unprivileged uid: it cannot read a private folder it needs."""


@dataclass(frozen=True)
class Limits:
    """What one sandboxed agent may use. Every limit binds the agent and all its children."""

    memory_mb: int = 4096
    """Total memory (proportional set size) of all its processes, and each one's address space."""
    max_processes: int = 64
    """Processes and threads it may hold at once (RLIMIT_NPROC)."""
    time_limit_s: float | None = None
    """Wall-clock seconds before it is killed (None: no limit); CPU time is capped just above it."""
    file_size_mb: int = 1024
    """Largest file it may write (its log included)."""
    scratch_mb: int = 512
    """Size of its private /tmp (and of /dev/shm)."""

    def prlimit_options(self) -> list[str]:
        options = [
            f"--as={self.memory_mb * 2**20}",
            f"--nproc={self.max_processes}",
            f"--fsize={self.file_size_mb * 2**20}",
            "--core=0",
        ]
        if self.time_limit_s is not None:
            options.append(f"--cpu={math.ceil(self.time_limit_s) + CPU_SLACK_S}")
        return options


def make_non_dumpable() -> None:
    """Forbid core dumps and ptrace-style access to this process's memory (Linux; else nothing).

    After this, /proc/PID/mem, /proc/PID/environ and the like are root's, so another process of
    the same (non-root) uid cannot read the secret out of this one.
    """
    _prctl(_PR_SET_DUMPABLE, 0)


def die_with_parent(signum: int = signal.SIGTERM) -> None:
    """Have the kernel send `signum` to this process when the thread that started it exits."""
    _prctl(_PR_SET_PDEATHSIG, signum)


def _prctl(option: int, value: int) -> None:
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(option, value, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), f"prctl({option}, {value}) failed")


def python_paths() -> list[Path]:
    """What this Python needs to start and import: its installation, its virtual environment, and
    the source folder of every project installed in it in editable mode (PEP 610 direct_url.json)."""
    paths = {Path(sys.base_prefix).resolve(), Path(sys.prefix).resolve(), Path(sys.executable).resolve().parent}
    for distribution in importlib.metadata.distributions():
        text = distribution.read_text("direct_url.json")
        if not text:
            continue
        origin = json.loads(text)
        url = urlparse(origin.get("url", ""))
        if origin.get("dir_info", {}).get("editable") and url.scheme == "file":
            paths.add(Path(unquote(url.path)))
    return sorted(path for path in paths if path.exists())


def toolchain_homes() -> dict[str, Path]:
    """Where compilers outside the system folders keep their toolchains, as the environment
    variables that name them: rustup's cargo (CARGO_HOME) and toolchains (RUSTUP_HOME)."""
    homes = {
        "CARGO_HOME": os.environ.get("CARGO_HOME", Path.home() / ".cargo"),
        "RUSTUP_HOME": os.environ.get("RUSTUP_HOME", Path.home() / ".rustup"),
    }
    return {name: Path(path).resolve() for name, path in homes.items() if Path(path).is_dir()}


@dataclass(frozen=True)
class Bind:
    """A host folder shown at another path inside the sandbox (a staged copy at its original path)."""

    source: Path
    target: Path
    writable: bool = False


class Sandbox:
    """bwrap command lines for untrusted programs.

    `readable` folders are bound read-only at their own paths; `hidden` folders are covered by
    an empty tmpfs wherever a readable bind would expose them (the leaderboard's output, say).
    """

    def __init__(self, readable: Sequence[Path] = (), hidden: Sequence[Path] = (), limits: Limits = Limits()):
        self.readable = sorted({Path(p).resolve() for p in [*python_paths(), *readable]})
        self.hidden = [Path(p).resolve() for p in hidden]
        self.limits = limits

    def command(self, argv: Sequence[str], cwd: Path, *, uid: int | None, binds: Sequence[Bind] = ()) -> list[str]:
        """The command that runs `argv` in `cwd` inside the sandbox.

        `uid` is the pool uid to drop to when we are root (see `uid_slot`), None otherwise.
        `binds` go over everything else; `cwd` is bound read-only unless it lies in one of them.
        """
        bwrap = shutil.which("bwrap")
        if bwrap is None:
            raise SandboxUnavailable("bwrap (bubblewrap) is not installed: apt-get install bubblewrap")
        command = [
            bwrap,
            "--unshare-pid",
            "--unshare-ipc",
            "--unshare-net",
            "--unshare-uts",
            "--unshare-cgroup-try",
            "--die-with-parent",
            "--new-session",
            "--hostname",
            "sandbox",
        ]
        if uid is None:
            command += [
                "--unshare-user",
                "--uid",
                str(UNPRIVILEGED_UID),
                "--gid",
                str(UNPRIVILEGED_UID),
                "--disable-userns",
            ]
        scratch = str(self.limits.scratch_mb * 2**20)
        command += [
            "--proc",
            "/proc",
            "--dev",
            "/dev",
            "--perms",
            "1777",
            "--size",
            scratch,
            "--tmpfs",
            "/tmp",
            "--perms",
            "1777",
            "--size",
            scratch,
            "--tmpfs",
            "/dev/shm",
        ]
        for system in SYSTEM_PATHS:
            if os.path.islink(system):
                command += ["--symlink", os.readlink(system), system]
            elif os.path.isdir(system):
                command += ["--ro-bind", system, system]
        cwd = Path(cwd).resolve()
        named = _files_named(argv, cwd)
        readable = set(self.readable) | {path.parent for path in named}
        if not any(_within(cwd, bind.target) for bind in binds):
            readable.add(cwd)
        if uid is not None:
            _require_readable_by_anyone([*readable, *named])
        bound = [Path(path) for path in SYSTEM_PATHS]
        made = {Path("/tmp"), Path("/dev"), Path("/proc")}
        for path in sorted(readable):
            if not any(_within(path, b) for b in bound):
                command += _folders_above(path, bound, made) + ["--ro-bind", str(path), str(path)]
                bound.append(path)
        for path in self.hidden:
            if any(_within(path, b) for b in bound):
                command += ["--tmpfs", str(path)]
        for bind in binds:
            command += _folders_above(bind.target, bound, made)
            command += ["--bind" if bind.writable else "--ro-bind", str(bind.source), str(bind.target)]
        # The sandbox's own root and /dev are tmpfs that bwrap made: read-only too (its /tmp and /dev/shm stay apart).
        command += ["--remount-ro", "/", "--remount-ro", "/dev", "--chdir", str(cwd)]
        if uid is not None:  # root: bwrap keeps only what it takes to drop to the pool uid
            command += [
                "--cap-drop",
                "ALL",
                "--cap-add",
                "CAP_SETUID",
                "--cap-add",
                "CAP_SETGID",
                "--cap-add",
                "CAP_SETPCAP",
                "--",
                _tool("setpriv"),
                f"--reuid={uid}",
                f"--regid={uid}",
                "--clear-groups",
                "--inh-caps=-all",
                "--bounding-set=-all",
                "--no-new-privs",
            ]
        return command + ["--", _tool("prlimit"), *self.limits.prlimit_options(), "--", *argv]


def _files_named(argv: Sequence[str], cwd: Path) -> list[Path]:
    """The files the command line names (`python /some/agent.py`): their folders must be visible."""
    files = []
    for argument in argv:
        path = (cwd / argument).resolve() if argument and "\0" not in argument else None
        if path is not None and path.is_file():
            files.append(path)
    return files


def _require_readable_by_anyone(paths: Sequence[Path]) -> None:
    """An unprivileged uid reads only what the host lets any user read; say so before it fails."""
    for path in paths:
        needed = 0o005 if path.is_dir() else 0o004  # folders: read and search; files: read
        if path.exists() and path.stat().st_mode & needed != needed:
            raise NotReadable(
                f"the sandboxed agent runs as an unprivileged uid and cannot read {path} "
                f"(mode {path.stat().st_mode & 0o777:o}): make it readable by others (chmod o+r"
                f"{'x' if path.is_dir() else ''})"
            )


def _within(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def _folders_above(path: Path, bound: list[Path], made: set[Path]) -> list[str]:
    """Create the folders above a bind that no bind or tmpfs provides, as 0755 (bwrap would copy
    their host modes, and root's home is 0700). They live in the sandbox's own root or /tmp."""
    options = []
    for parent in reversed(path.parents):
        if parent != Path("/") and parent not in made and not any(_within(parent, b) for b in bound):
            options += ["--perms", "0755", "--dir", str(parent)]
            made.add(parent)
    return options


def _tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        raise SandboxUnavailable(f"{name} (util-linux) is needed to sandbox agents")
    return path


@contextlib.contextmanager
def uid_slot() -> Iterator[int | None]:
    """A pool uid no other live sandbox holds (for as long as the block runs); None unless root.

    The pool is shared by every rlbench process on the machine through lock files in a folder
    only root can open, so two concurrent cells never share a uid (and so never share a
    process count).
    """
    if os.geteuid() != 0:
        yield None
        return
    folder = Path(tempfile.gettempdir()) / "rlbench-sandbox-uids"
    folder.mkdir(mode=0o700, exist_ok=True)
    status = folder.lstat()
    if status.st_uid != 0 or status.st_mode & 0o077 or not folder.is_dir() or folder.is_symlink():
        raise SandboxUnavailable(f"{folder} must be a folder of root's alone (mode 0700): remove it")
    for slot in range(SANDBOX_UID_SLOTS):
        with open(folder / str(slot), "a") as lock:
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                continue
            yield SANDBOX_UID_BASE + slot
            return
    raise SandboxUnavailable(f"all {SANDBOX_UID_SLOTS} sandbox uids are in use")


@functools.cache
def check_available() -> None:
    """Raise SandboxUnavailable, with bwrap's own reason, unless a sandbox starts here."""
    sandbox = Sandbox(limits=Limits(memory_mb=512, time_limit_s=30))
    with uid_slot() as uid:
        command = sandbox.command(["/bin/true"], Path("/usr"), uid=uid)  # a folder it binds anyway
        try:
            result = subprocess.run(command, capture_output=True, text=True, timeout=30, check=False)
        except (OSError, subprocess.TimeoutExpired) as error:
            raise SandboxUnavailable(f"bwrap did not run: {error}") from None
    if result.returncode != 0:
        reason = (result.stderr.strip().splitlines() or [f"exit code {result.returncode}"])[-1]
        raise SandboxUnavailable(f"bwrap cannot create the sandbox here: {reason}")


def memory_use_mb(root: int) -> float:
    """The proportional set size of `root` and all its descendants, in MiB (0 once they are gone).

    Shared pages count once in all (split between the processes that share them), so a forked
    worker is charged only for what it adds.
    """
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat", "rb") as handle:
                    parent = int(handle.read().rsplit(b")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(parent, []).append(int(entry))
    total_kb, stack = 0, [root]
    while stack:
        pid = stack.pop()
        stack.extend(children.get(pid, ()))
        try:
            with open(f"/proc/{pid}/smaps_rollup", "rb") as handle:
                for line in handle:
                    if line.startswith(b"Pss:"):
                        total_kb += int(line.split()[1])
                        break
        except (OSError, ValueError):
            continue
    return total_kb / 1024
