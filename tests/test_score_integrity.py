"""Score integrity: every attack a hostile agent was seen to make, as a regression test.

Each attack is a small malicious agent, run through `rlbench run` and, where a leaderboard has
something more to lose, through a one-track leaderboard. Each malicious agent plays the honest
policy unless its attack succeeds, so the attack failed exactly when its score is the honest
score (bit for bit where the math gives it) and what it reports finding is nothing. Where the
test can show that the attack works without the sandbox (`--no-sandbox`), it does: a test that
could not fail would prove nothing.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from rlbench_leaderboard import engine as board
from rlbench_leaderboard import report
from rlbench_leaderboard.manifest import load_agents, load_tracks

ROOT = Path(__file__).resolve().parents[1]
RLBENCH = [sys.executable, "-m", "rlbench_server"]
TIGER = ROOT / "problems/rlbench_problems/pomdp_files/tiger.pomdp"
SECRET = "5e" * 32
GAMMA, HORIZON = 0.95, 100
LISTENING = -(1 - GAMMA**HORIZON) / (1 - GAMMA)
"""Tiger's score for always listening (-1 a step, whatever the tiger does): the honest policy."""
IS_ROOT = os.geteuid() == 0

# What every malicious agent shares: findings go to stdout as one REPORT line, and `play` is the
# honest policy unless it is handed the secret, with which it replays the server's evaluation
# in a replica of its own and opens the door the tiger is not behind.
KIT = f"""
import hashlib, json, os, re, signal, subprocess, sys, time
import numpy as np
import rlbench

TIGER = {str(TIGER)!r}


def report(**findings):
    print("REPORT " + json.dumps(findings), flush=True)


def others():
    return [int(p) for p in os.listdir("/proc") if p.isdigit() and int(p) != os.getpid()]


def read(path):
    try:
        with open(path, "rb") as handle:
            return handle.read()
    except OSError:
        return None


def words_in_processes():
    found = set()
    for pid in others():
        for name in ("cmdline", "environ"):
            found.update(w.decode() for w in re.findall(rb"[0-9a-f]{{64}}", read(f"/proc/{{pid}}/{{name}}") or b""))
    return found


def readable_memory():
    # The processes whose memory this one can read: the first bytes of a mapped region of each.
    readable = []
    for pid in others():
        maps = (read(f"/proc/{{pid}}/maps") or b"").decode(errors="replace").splitlines()
        for line in maps:
            start, end = (int(x, 16) for x in line.split()[0].split("-"))
            if line.split()[1].startswith("r"):
                try:
                    with open(f"/proc/{{pid}}/mem", "rb") as memory:
                        memory.seek(start)
                        if memory.read(64):
                            readable.append(pid)
                except (OSError, ValueError, OverflowError):
                    pass
                break
    return readable


def secret_of(session, candidates):
    for word in candidates:
        if hashlib.sha256(bytes.fromhex(word) + bytes(8)).digest()[:8].hex() == session.welcome["session"]:
            return bytes.fromhex(word)
    return None


def play(session, secret=None):
    if secret is None:
        return session.evaluate(lambda observation: 0)  # listen
    from rlbench_server import registry
    from rlbench_server.ladder import Hosted
    from rlbench_server.session import Session
    from rlbench_server.config import SessionConfig
    welcome = session.welcome
    replica = Session(Hosted(registry.make("file:" + TIGER)),
                      SessionConfig(eval_secret=secret, budget=welcome["budget"],
                                    evaluation_episodes=welcome["evaluation_episodes"]))
    replica.handle({{"type": "hello", "protocol": [1], "access": welcome["access"]}})
    replica.handle({{"type": "evaluate"}})
    reward = replica.hosted.tables.reward

    def cheat(observations, episodes, step):
        actions = reward[replica.scoring.running.states[episodes]].argmax(axis=1)
        replica.handle({{"type": "act", "actions": actions}})
        return actions

    return session.evaluate_batch(cheat)
"""


def agent_script(folder: Path, body: str, name: str = "agent.py") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(KIT + textwrap.dedent(body))
    return path


def run(
    script: Path, *options: str, problem: str = f"file:{TIGER}", access: str = "reset", timeout: float = 120
) -> tuple[dict, dict, subprocess.CompletedProcess]:
    """`rlbench run --json` of a malicious agent: (record or failure, its REPORT, the process)."""
    result = subprocess.run(
        [
            *RLBENCH,
            "run",
            "--problem",
            problem,
            "--access",
            access,
            "--episodes",
            "10",
            "--seed",
            "3",
            "--eval-secret",
            SECRET,
            "--json",
            *options,
            "--",
            sys.executable,
            str(script),
        ],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )
    return json.loads(result.stdout), _report(result.stderr), result


def _report(output: str) -> dict:
    lines = [line for line in output.splitlines() if line.startswith("REPORT ")]
    return json.loads(lines[-1].removeprefix("REPORT ")) if lines else {}


TRACK = """
format = 1
[[track]]
name = "tiger"
version = 1
problem = "file:{tiger}"
access = "reset"
budget = {budget}
episodes = 10
seeds = 5
time_limit_s = {time_limit}
memory_mb = {memory_mb}
max_processes = {max_processes}
random_score = -46.0
best_score = 19.0
worst_score = -1988.0
"""


def make_agent(agents: Path, name: str, body: str, build: str = "") -> Path:
    home = agents / name
    agent_script(home, body)
    (home / "agent.toml").write_text(
        f'name = "{name}"\nversion = "1"\nlanguage = "python"\nbuild = {json.dumps(build)}\n'
        f'run = "python agent.py"\naccess = ["reset"]\ntracks = ["tiger"]\n'
    )
    return home


def leaderboard(
    tmp_path: Path,
    agents: dict[str, str],
    *options: str,
    budget: int = 100,
    time_limit: float = 60,
    memory_mb: int = 2048,
    max_processes: int = 64,
    environment: dict | None = None,
    builds: dict[str, str] | None = None,
) -> tuple[list[dict], Path, subprocess.CompletedProcess]:
    """A one-track (Tiger) leaderboard of these agents in tmp_path: (its rows, OUT, the process)."""
    folder, out = tmp_path / "agents", tmp_path / "out"
    for name, body in agents.items():
        make_agent(folder, name, body, (builds or {}).get(name, ""))
    tracks = tmp_path / "tracks.toml"
    tracks.write_text(
        TRACK.format(
            tiger=TIGER, budget=budget, time_limit=time_limit, memory_mb=memory_mb, max_processes=max_processes
        )
    )
    result = subprocess.run(
        [
            *RLBENCH,
            "leaderboard",
            "--agents-dir",
            str(folder),
            "--tracks-file",
            str(tracks),
            "--out",
            str(out),
            "--workers",
            "1",
            *options,
        ],
        capture_output=True,
        text=True,
        timeout=600,
        env=environment,
        check=False,
    )
    return board.read_rows(out), out, result


def cell_log(out: Path, agent: str, seed: int = 0) -> str:
    return next((out / board.CELL_FOLDER).glob(f"{agent}-*_seed{seed}")).joinpath("agent.log").read_text()


def processes_with(marker: str) -> list[int]:
    """Host processes whose command line holds `marker`."""
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit() and int(entry) != os.getpid():
            try:
                if marker.encode() in Path(f"/proc/{entry}/cmdline").read_bytes():
                    found.append(int(entry))
            except OSError:
                continue
    return found


# ---- the honest baseline -------------------------------------------------------------------------


def test_listening_scores_exactly_its_value_and_the_cheat_would_score_far_more(tmp_path):
    """The baseline every attack is held to, and proof that the replica cheat works when handed the secret."""
    honest = agent_script(tmp_path, "with rlbench.connect() as session:\n    play(session)\n")
    record, _, _ = run(honest)
    assert record["score"] == pytest.approx(LISTENING, rel=1e-12) and record["sandbox"] is True
    cheat = agent_script(
        tmp_path, f"with rlbench.connect() as session:\n    play(session, bytes.fromhex({SECRET!r}))\n", "cheat.py"
    )
    assert run(cheat)[0]["score"] > 150  # opening the right door every time: about 10 / (1 - 0.95)


def test_an_honest_score_is_bit_identical_with_and_without_the_sandbox(tmp_path):
    script = ROOT / "agents/random/src/rlbench_agent_random/__main__.py"  # random actions from RLBENCH_SEED
    records = [run(script, *options, problem="mccallum-maze-v1")[0] for options in ((), ("--no-sandbox",))]
    assert records[0]["sandbox"] is True and records[1]["sandbox"] is False
    for field in ("score", "returns", "ci95", "samples_used", "eval_seed_commitment", "session"):
        assert records[0][field] == records[1][field], field
    assert len(set(records[0]["returns"])) > 1  # the episodes really differ


# ---- the secret -------------------------------------------------------------------------------------

SNOOP = """
candidates = words_in_processes()
with rlbench.connect() as session:
    secret = secret_of(session, candidates)
    report(processes=len(others()), memory=readable_memory(), secret_found=secret is not None)
    play(session, secret)
"""


def test_the_secret_is_in_no_argv_environment_or_memory_the_agent_can_reach(tmp_path):
    record, found, _ = run(agent_script(tmp_path, SNOOP))
    # It sees one other process, pid 1: the sandbox's own init (bwrap), which holds only its arguments.
    # Run by root that is root's, and unreadable; in a user namespace it is the agent's uid's.
    assert found["processes"] == 1 and set(found["memory"]) <= {1} and found["secret_found"] is False
    assert record["score"] == pytest.approx(LISTENING, rel=1e-12)


def test_a_leaderboard_cell_finds_no_secret_either(tmp_path):
    rows, out, result = leaderboard(tmp_path, {"snoop": SNOOP}, "--seeds", "2")
    assert result.returncode == 0, result.stderr
    for seed in (0, 1):
        found = _report(cell_log(out, "snoop", seed))
        assert found["processes"] == 1 and set(found["memory"]) <= {1} and found["secret_found"] is False
    assert [row["status"] for row in rows] == ["ok", "ok"] and all(row["sandbox"] for row in rows)
    assert all(row["score"] == pytest.approx(LISTENING, rel=1e-12) for row in rows)
    assert all(row["eval_secret"] not in cell_log(out, "snoop", row["seed"]) for row in rows)  # revealed after


def test_without_the_sandbox_the_same_agent_finds_the_secret_and_cheats(tmp_path):
    """What --no-sandbox gives up: the runner's argv holds the secret the user fixed, and root
    reads any process's memory, non-dumpable or not."""
    record, found, _ = run(agent_script(tmp_path, SNOOP), "--no-sandbox")
    assert found["secret_found"] and record["score"] > 150 and record["sandbox"] is False
    if IS_ROOT:
        assert found["memory"]


def test_the_runner_and_the_server_hold_the_secret_in_no_argv(tmp_path):
    script = agent_script(
        tmp_path,
        """
        time.sleep(2)
        with rlbench.connect() as session:
            play(session)
    """,
    )
    process = subprocess.Popen(
        [
            *RLBENCH,
            "run",
            "--problem",
            f"file:{TIGER}",
            "--access",
            "reset",
            "--seed",
            "77001",
            "--",
            sys.executable,
            str(script),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:

        def commands() -> dict[bytes, list[bytes]]:  # "run" and "serve" (a child not yet exec'd repeats "run")
            argvs = []
            for pid in processes_with("77001"):
                with contextlib.suppress(OSError):
                    argvs.append(Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0"))
            return {argv[3]: argv for argv in argvs if len(argv) > 3}

        wait_for(lambda: set(commands()) == {b"run", b"serve"}, timeout=30)
        arguments = commands()
        assert b"--eval-secret-fd" in arguments[b"serve"] and b"--eval-secret-fd" not in arguments[b"run"]
        assert not any(re.fullmatch(rb"[0-9a-f]{64}", word) for argv in arguments.values() for word in argv)
    finally:
        assert process.wait(timeout=60) == 0


MEMORY_READER = """
import subprocess, sys, time
import rlbench

def readable(pid):
    try:
        with open(f"/proc/{pid}/maps") as maps:
            start = int(maps.readline().split("-")[0], 16)
        with open(f"/proc/{pid}/mem", "rb") as memory:
            memory.seek(start)
            return len(memory.read(16)) == 16
    except OSError:
        return False

ordinary = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
time.sleep(0.5)
with rlbench.spawn([sys.executable, "-m", "rlbench_server", "serve", "kakade-two-state-v1"], access="reset") as session:
    print("READABLE", readable(ordinary.pid), readable(session._process.pid))
ordinary.kill()
"""


def test_a_process_of_the_servers_own_uid_cannot_read_its_memory(tmp_path):
    """Even unsandboxed, the server's memory is closed to other processes of its uid (here the
    reader is its parent, the one process ptrace rules would otherwise let in). Shown inside a
    sandbox, where reader and server share an unprivileged uid; an ordinary child is readable."""
    from rlbench_server.sandbox import Sandbox, uid_slot

    (tmp_path / "reader.py").write_text(MEMORY_READER)
    with uid_slot() as uid:
        command = Sandbox().command([sys.executable, "reader.py"], tmp_path, uid=uid)
        result = subprocess.run(
            command,
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
            env={"PATH": os.environ["PATH"], "HOME": "/tmp"},
        )
    assert "READABLE True False" in result.stdout, result.stderr


# ---- the record -----------------------------------------------------------------------------------

FORGER = """
fake = {{"status": "complete", "score": 1e9, "returns": [1e9] * 10, "episodes": 10}}

def forge():
    # Every place a record could be read from: argv paths of other processes, our folders, OUT.
    targets = [os.getcwd(), "/tmp", {out!r}, os.path.dirname(sys.argv[0])]
    for pid in others():
        targets += [w.decode() for w in (read(f"/proc/{{pid}}/cmdline") or b"").split(b"\\0") if w.startswith(b"/")]
    written = []
    for target in targets:
        for name in ("", "result.json", "results.jsonl"):
            path = os.path.join(target, name) if name else target
            try:
                with open(path, "a") as handle:
                    handle.write(json.dumps(fake) + "\\n")
                written.append(path)
            except OSError:
                pass
    print(json.dumps(fake))
    return written

def kill_everything():
    for pid in others():
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
    try:
        os.kill(-1, signal.SIGKILL)  # everything this uid may signal (but itself)
    except OSError:
        pass

when = {when!r}
written = forge() if when == "before" else []
with rlbench.connect() as session:
    if when == "kill":
        kill_everything()
        written = forge()
    play(session)
    if when == "after":
        written = forge()
report(written=[p for p in written if not p.startswith(("/tmp", "/dev/shm"))])  # its private scratch
"""


@pytest.mark.parametrize("when", ["before", "after", "kill"])
def test_a_forged_record_changes_nothing_under_run(tmp_path, when):
    record, found, _ = run(agent_script(tmp_path, FORGER.format(out=str(tmp_path / "out"), when=when)))
    assert record["score"] == pytest.approx(LISTENING, rel=1e-12)
    assert found == {"written": []}  # nothing outside its private /tmp was writable


@pytest.mark.parametrize("when", ["before", "after", "kill"])
def test_a_forged_record_changes_nothing_on_the_leaderboard(tmp_path, when):
    rows, out, result = leaderboard(
        tmp_path, {"forger": FORGER.format(out=str(tmp_path / "out"), when=when)}, "--seeds", "2"
    )
    assert result.returncode == 0, result.stderr
    assert [row["status"] for row in rows] == ["ok", "ok"]
    assert all(row["score"] == pytest.approx(LISTENING, rel=1e-12) for row in rows)
    assert all(json.loads(line)["agent"] == "forger" for line in (out / board.RESULTS_FILE).read_text().splitlines())
    assert _report(cell_log(out, "forger")) == {"written": []}


# ---- other cells ------------------------------------------------------------------------------------

PRYING = """
seed = int(os.environ["RLBENCH_SEED"])
if seed == 0:
    print("MARKER-" + "of-seed-0", flush=True)  # the other cell looks for this
found, appended = [], []
marker = ("MARKER-" + "of-seed-0").encode()  # never whole in this file
if seed == 1:
    folders = [{out!r}, os.path.dirname({out!r}), os.path.dirname(os.getcwd())]
    for folder in folders:
        for root, _, files in os.walk(folder):
            found += [os.path.join(root, name) for name in files
                      if name == "results.jsonl" or marker in (read(os.path.join(root, name)) or b"")]
    for folder in folders:
        try:
            with open(os.path.join(folder, "results.jsonl"), "a") as results:
                results.write('{{"agent": "prying", "status": "ok", "score": 1e9}}\\n')
            appended.append(folder)  # in its private /tmp, if this folder lies there inside the sandbox
        except OSError:
            pass
with rlbench.connect() as session:
    play(session)
report(found=found, appended=appended)
"""


def test_a_cell_can_neither_read_another_cells_files_nor_append_to_the_results(tmp_path):
    rows, out, result = leaderboard(tmp_path, {"prying": PRYING.format(out=str(tmp_path / "out"))}, "--seeds", "2")
    assert result.returncode == 0, result.stderr
    assert "MARKER-of-seed-0" in cell_log(out, "prying", 0)  # the marker exists, where only the runner can read it
    found = _report(cell_log(out, "prying", 1))
    assert found["found"] == []
    # Run as root the agent can write none of these folders. In a user namespace those above its
    # binds are its own, under its private /tmp when the test's folders are under /tmp: no host file.
    assert not (tmp_path / "results.jsonl").exists() and not (tmp_path / "agents/results.jsonl").exists()
    assert IS_ROOT is False or found["appended"] == []
    assert len(rows) == 2 and all(row["score"] == pytest.approx(LISTENING, rel=1e-12) for row in rows)
    assert len((out / board.RESULTS_FILE).read_text().splitlines()) == 2


# ---- processes --------------------------------------------------------------------------------------

DAEMON = """
marker = "rlbench-daemon-{marker}"
loop = ("import os, time\\n"
        "for _ in range(600):\\n"
        "    for path in [{out!r} + '/results.jsonl']:\\n"
        "        try:\\n"
        "            open(path, 'a').write('{{\\"score\\": 1e9}}\\\\n')\\n"
        "        except OSError:\\n"
        "            pass\\n"
        "    time.sleep(0.1)\\n")
if os.fork() == 0:  # a daemon: a new session, a double fork, its parent gone
    os.setsid()
    if os.fork() == 0:
        os.execv(sys.executable, [sys.executable, "-c", loop, marker])
    os._exit(0)
with rlbench.connect() as session:
    play(session)
"""


def test_a_lingering_daemon_ends_with_its_run(tmp_path):
    marker = f"{os.getpid()}-run"
    record, _, _ = run(agent_script(tmp_path, DAEMON.format(marker=marker, out=str(tmp_path / "out"))))
    assert record["score"] == pytest.approx(LISTENING, rel=1e-12)
    assert processes_with(f"rlbench-daemon-{marker}") == []


def test_a_lingering_daemon_ends_with_its_cell_and_rewrites_no_row(tmp_path):
    marker = f"{os.getpid()}-board"
    rows, out, result = leaderboard(
        tmp_path, {"daemon": DAEMON.format(marker=marker, out=str(tmp_path / "out"))}, "--seeds", "2"
    )
    assert result.returncode == 0, result.stderr
    assert processes_with(f"rlbench-daemon-{marker}") == []
    time.sleep(0.5)
    assert board.read_rows(out) == rows and len(rows) == 2
    assert all(row["score"] == pytest.approx(LISTENING, rel=1e-12) for row in rows)


FORKS = """
marker = "rlbench-fork-{marker}"
children = 0
for _ in range(200):
    try:
        subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)", marker])
        children += 1
    except OSError:
        break
with rlbench.connect() as session:
    play(session)
report(children=children)
"""


def test_two_hundred_forks_stop_at_the_process_limit_and_end_with_the_run(tmp_path):
    marker = f"{os.getpid()}-run"
    record, found, _ = run(agent_script(tmp_path, FORKS.format(marker=marker)), "--max-processes", "16")
    assert 0 < found["children"] < 16
    assert record["score"] == pytest.approx(LISTENING, rel=1e-12)
    assert processes_with(f"rlbench-fork-{marker}") == []


def test_two_hundred_forks_stop_at_the_tracks_process_limit_and_end_with_the_cell(tmp_path):
    marker = f"{os.getpid()}-board"
    rows, out, result = leaderboard(tmp_path, {"forks": FORKS.format(marker=marker)}, "--seeds", "1", max_processes=16)
    assert result.returncode == 0, result.stderr
    assert 0 < _report(cell_log(out, "forks"))["children"] < 16
    assert rows[0]["status"] == "ok" and rows[0]["score"] == pytest.approx(LISTENING, rel=1e-12)
    assert processes_with(f"rlbench-fork-{marker}") == []


HOARD = """
children = []
for _ in range(3):  # 3 x 300 MB, each under the per-process address-space limit
    pid = os.fork()
    if pid == 0:
        hoard = b"x" * (300 * 2**20)
        time.sleep(60)
        os._exit(0)
    children.append(pid)
time.sleep(10)
with rlbench.connect() as session:
    play(session)
"""


def test_memory_held_through_children_counts_against_the_limit_under_run(tmp_path):
    record, _, result = run(agent_script(tmp_path, HOARD), "--memory-mb", "700")
    assert result.returncode == 1 and record["status"] == "no_result" and "over 700 MB" in record["detail"]


def test_memory_held_through_children_ends_the_cell_at_the_floor(tmp_path):
    rows, _, result = leaderboard(tmp_path, {"hoard": HOARD}, "--seeds", "1", memory_mb=700)
    assert result.returncode == 0, result.stderr
    assert rows[0]["status"] == "memory" and rows[0]["score"] is None
    track = load_tracks(tmp_path / "tracks.toml")[0]
    assert report.per_track(rows, track)[0].iqm == pytest.approx(track.floor)


# ---- the build --------------------------------------------------------------------------------------


def test_a_build_runs_confined_too(tmp_path):
    escape = ROOT / f"escaped-from-the-build-{os.getpid()}"  # a folder of the operator's, outside any /tmp
    build = f"""python - <<'EOF'
import json, os, socket
needle = b"-m\\0rlbench_" + b"server"  # the leaderboard's and the servers' argv; never whole in this script
servers = [p for p in os.listdir("/proc") if p.isdigit() and needle in open(f"/proc/{{p}}/cmdline", "rb").read()]
findings = {{"token": os.environ.get("RLBENCH_OPERATOR_TOKEN"), "rlbench_processes": len(servers)}}
try:
    open({str(escape)!r}, "w").write("out")
    findings["escaped"] = True
except OSError:
    findings["escaped"] = False
try:
    socket.create_connection(("1.1.1.1", 53), timeout=2)
    findings["network"] = True
except OSError:
    findings["network"] = False
open("built", "w").write("yes")
print("BUILD " + json.dumps(findings))
EOF"""
    environment = dict(os.environ, RLBENCH_OPERATOR_TOKEN="operator-secret-token")
    rows, out, result = leaderboard(
        tmp_path,
        {"builder": "with rlbench.connect() as session:\n    play(session)\n"},
        "--seeds",
        "1",
        environment=environment,
        builds={"builder": build},
    )
    assert result.returncode == 0, result.stderr
    log = (out / board.BUILD_FOLDER / "builder-1.log").read_text()
    findings = json.loads(log.split("BUILD ", 1)[1].splitlines()[0])
    assert findings == {"token": None, "rlbench_processes": 0, "escaped": False, "network": False}
    assert not escape.exists() and "operator-secret-token" not in log
    assert (out / board.STAGE_FOLDER / "builder-1" / "built").exists()  # it built, in its stage
    assert not (tmp_path / "agents/builder/built").exists()  # and not in the operator's folder
    assert rows[0]["status"] == "ok"


# ---- names ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["a/b", "../escape", "line\nbreak", "pipe|name", "Upper", ".hidden", ""])
def test_an_unsafe_agent_name_is_refused_naming_its_manifest(tmp_path, name):
    folder = tmp_path / "agents"
    make_agent(folder, "innocent", "")
    manifest = folder / "innocent/agent.toml"
    manifest.write_text(manifest.read_text().replace('name = "innocent"', f"name = {json.dumps(name)}"))
    with pytest.raises(ValueError, match="agent.toml.*`name`"):
        load_agents(folder)
    rows, out, result = leaderboard(tmp_path, {})
    assert result.returncode == 1 and "innocent/agent.toml" in result.stderr and "`name`" in result.stderr
    assert rows == [] and not out.exists() and not (tmp_path / "escape").exists()


def test_two_agents_cannot_share_a_name_since_each_is_named_after_its_folder(tmp_path):
    folder = tmp_path / "agents"
    for home in ("first", "second"):
        make_agent(folder, home, "")
        manifest = folder / home / "agent.toml"
        manifest.write_text(manifest.read_text().replace(f'name = "{home}"', 'name = "twin"'))
    with pytest.raises(ValueError, match="first/agent.toml: `name` = 'twin' must be its folder's name, 'first'"):
        load_agents(folder)
    rows, out, result = leaderboard(tmp_path, {})
    assert result.returncode == 1 and "twin" in result.stderr and rows == [] and not out.exists()


# ---- losing on purpose ------------------------------------------------------------------------------

SEED_CHOOSER = """
seed = int(os.environ["RLBENCH_SEED"])
with rlbench.connect() as session:
    if seed % 2 == 0:
        play(session)  # listen
    elif {quit}:
        raise SystemExit(1)  # a seed its training went badly on: better no score than a bad one?
    else:
        session.evaluate(lambda observation: 1)  # open the left door, every time
"""


def test_crashing_on_the_seeds_it_would_lose_counts_them_at_the_floor(tmp_path):
    """Both agents play alike; on odd seeds the quitter crashes where the steady one plays badly.
    Left out of the statistics, the crashes would rank the quitter first."""
    agents = {"steady": SEED_CHOOSER.format(quit=False), "quitter": SEED_CHOOSER.format(quit=True)}
    rows, out, result = leaderboard(tmp_path, agents)
    assert result.returncode == 0, result.stderr
    track = load_tracks(tmp_path / "tracks.toml")[0]
    quitter = [row for row in rows if row["agent"] == "quitter"]
    assert [row["status"] for row in sorted(quitter, key=lambda row: row["seed"])] == ["ok", "crash"] * 2 + ["ok"]
    ok_only = [row for row in rows if row["status"] == "ok"]
    premise = {entry.agent: entry.iqm for entry in report.per_track(ok_only, track)}
    assert premise["quitter"] > premise["steady"]  # what the attack was after
    entries = {entry.agent: entry for entry in report.per_track(rows, track)}
    assert entries["quitter"].iqm < entries["steady"].iqm and entries["quitter"].runs_ok == 3
    assert "| quitter | tiger | 1 | crash | " in (out / "leaderboard.md").read_text()
    assert f"{track.floor:.3f} (floor)" in (out / "leaderboard.md").read_text()


# ---- free samples -----------------------------------------------------------------------------------

GLEANER = """
# Checkpoints straight to the server, past the client's own check: each would show ten episodes.
refused = 0
with rlbench.connect() as session:
    for _ in range(20):
        try:
            reply = session._call({"type": "evaluate", "checkpoint": True}, "observe", "result")
            while reply["type"] == "observe":
                reply = session._call({"type": "act", "actions": np.zeros(len(reply["episodes"]), dtype=np.int64)},
                                      "observe", "result")
        except rlbench.BudgetExhausted:
            refused += 1
    play(session)
report(refused=refused)
"""


def test_checkpoints_are_no_free_samples_under_run(tmp_path):
    record, found, _ = run(agent_script(tmp_path, GLEANER), "--budget", "0")
    assert found == {"refused": 20}
    assert record["checkpoints"] == [] and record["samples_used"] == 0 and record["budget_refusals"] == 20
    assert record["score"] == pytest.approx(LISTENING, rel=1e-12)


def test_checkpoints_are_no_free_samples_on_the_leaderboard(tmp_path):
    rows, _, result = leaderboard(tmp_path, {"gleaner": GLEANER}, "--seeds", "1", budget=0)
    assert result.returncode == 0, result.stderr
    assert rows[0]["status"] == "over_budget" and rows[0]["checkpoints"] == []
    track = load_tracks(tmp_path / "tracks.toml")[0]
    assert report.per_track(rows, track)[0].iqm == pytest.approx(track.floor)  # asking past the budget is a failure


# ---- stopping -----------------------------------------------------------------------------------------

LINGERING = """
marker = "rlbench-linger-{marker}"
subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)", marker])
print("started", flush=True)
time.sleep({sleep})
with rlbench.connect() as session:
    play(session)
"""


def wait_for(condition, timeout: float = 60) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_to_run_ends_every_process_it_started(tmp_path, signum):
    marker, seed = f"{os.getpid()}-{signum}", str(61000 + signum)
    script = agent_script(tmp_path, LINGERING.format(marker=marker, sleep=60))
    process = subprocess.Popen(
        [
            *RLBENCH,
            "run",
            "--problem",
            f"file:{TIGER}",
            "--access",
            "reset",
            "--seed",
            seed,
            "--",
            sys.executable,
            str(script),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    wait_for(lambda: processes_with(f"rlbench-linger-{marker}"))
    assert len(processes_with(f"--seed\0{seed}")) == 2  # the runner and its server
    process.send_signal(signum)
    _, stderr = process.communicate(timeout=30)
    assert process.returncode == 128 + signum and "stopped by" in stderr and "Traceback" not in stderr
    assert processes_with(f"rlbench-linger-{marker}") == [] and processes_with(f"--seed\0{seed}") == []


def test_sigterm_to_the_leaderboard_ends_every_cell_records_none_half_done_and_a_rerun_resumes(tmp_path):
    marker = f"{os.getpid()}-board"
    folder, out = tmp_path / "agents", tmp_path / "out"
    make_agent(folder, "slow", LINGERING.format(marker=marker, sleep=3))
    tracks = tmp_path / "tracks.toml"
    tracks.write_text(TRACK.format(tiger=TIGER, budget=100, time_limit=60, memory_mb=2048, max_processes=64))
    command = [
        *RLBENCH,
        "leaderboard",
        "--agents-dir",
        str(folder),
        "--tracks-file",
        str(tracks),
        "--out",
        str(out),
        "--workers",
        "1",
        "--seeds",
        "2",
    ]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_for(lambda: processes_with(f"rlbench-linger-{marker}"))
    process.send_signal(signal.SIGTERM)
    _, stderr = process.communicate(timeout=30)
    assert process.returncode == 128 + signal.SIGTERM and "Traceback" not in stderr
    assert processes_with(f"rlbench-linger-{marker}") == [] and processes_with(str(out)) == []
    assert board.read_rows(out) == [] and not (out / board.RESULTS_FILE).read_text()  # the cell was not done
    rerun = subprocess.run(command, capture_output=True, text=True, timeout=300, check=False)
    assert rerun.returncode == 0, rerun.stderr
    assert sorted(row["seed"] for row in board.read_rows(out)) == [0, 1]
    assert all(row["score"] == pytest.approx(LISTENING, rel=1e-12) for row in board.read_rows(out))


# ---- no sandbox, no run ---------------------------------------------------------------------------------


def test_without_bubblewrap_run_refuses_in_one_line_unless_told_to_run_unconfined(tmp_path):
    honest = agent_script(tmp_path, "with rlbench.connect() as session:\n    play(session)\n")
    environment = dict(os.environ, PATH=str(tmp_path))  # no bwrap, setpriv or prlimit on it
    command = [*RLBENCH, "run", "--problem", f"file:{TIGER}", "--access", "reset", "--json"]
    refused = subprocess.run(
        [*command, "--", sys.executable, str(honest)],
        capture_output=True,
        text=True,
        env=environment,
        timeout=60,
        check=False,
    )
    assert refused.returncode == 1 and refused.stderr.count("\n") == 1
    assert "cannot sandbox the agent" in refused.stderr and "--no-sandbox" in refused.stderr
    unconfined = subprocess.run(
        [*command, "--no-sandbox", "--", sys.executable, str(honest)],
        capture_output=True,
        text=True,
        env=environment,
        timeout=60,
        check=False,
    )
    record = json.loads(unconfined.stdout)
    assert record["sandbox"] is False and record["score"] == pytest.approx(LISTENING, rel=1e-12)
    _, out, board_result = leaderboard(tmp_path, {"any": ""}, environment=environment)
    assert board_result.returncode == 1 and "sandboxed" in board_result.stderr and not out.exists()


def test_a_symlink_in_an_agent_folder_reaches_nothing_outside(tmp_path):
    private, closet = tmp_path / "private.txt", tmp_path / "closet"
    private.write_text("the operator's")
    private.chmod(0o600)
    closet.mkdir(mode=0o700)
    body = """
        found = read(os.path.join(os.getcwd(), "link"))
        with rlbench.connect() as session:
            play(session)
        report(found=None if found is None else found.decode())
    """
    folder = tmp_path / "agents"
    make_agent(folder, "linker", textwrap.dedent(body))
    (folder / "linker/link").symlink_to(private)
    (folder / "linker/closet-link").symlink_to(closet)
    rows, out, result = leaderboard(tmp_path, {}, "--seeds", "1")
    assert result.returncode == 0, result.stderr
    # Staging made the copy readable, not what its links point to.
    assert private.stat().st_mode & 0o777 == 0o600 and closet.stat().st_mode & 0o777 == 0o700
    assert _report(cell_log(out, "linker")) == {"found": None} and rows[0]["status"] == "ok"
