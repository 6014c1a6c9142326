"""The leaderboard's runner as a user meets it: manifests with per-track arguments, track lookup
across files, the agent hash in the cell key, provenance and the reproduction command in each
row, reruns, progress lines and the listing commands."""

import json
import os
import shlex
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from rlbench_leaderboard import engine as board
from rlbench_leaderboard.manifest import find_tracks, ignored, load_agent, load_agents, load_tracks

ROOT = Path(__file__).resolve().parents[2]
GAMMA, HORIZON = 0.9, 100
ALWAYS_STAY = (1 - GAMMA**HORIZON) / (1 - GAMMA)
"""The two-state MDP's discounted return when the agent always takes action 0 (stays, reward 1 a step)."""

TRACK = """
format = 1
[[track]]
name = "{name}"
version = 3
problem = "kakade-two-state-v1"
access = "reset"
budget = 50
episodes = 3
seeds = 5
time_limit_s = 60
memory_mb = 2048
random_score = 7.0
best_score = 18.0
worst_score = 0.0
"""

# Acts with the action given on its command line (default 0): arguments reach the agent.
ACTION_FROM_ARGS = """
import sys, rlbench
action = int(sys.argv[1]) if len(sys.argv) > 1 else 0
with rlbench.connect() as session:
    session.evaluate(lambda observation: action)
"""


def manifest(name: str, tracks: str = '[tracks]\n"tiny" = {}\n', extra: str = "") -> str:
    return (
        f'name = "{name}"\nversion = "1.2"\nlanguage = "python"\ndescription = "test agent"\n'
        f'run = "python agent.py"\naccess = ["reset"]\n{extra}{tracks}'
    )


def make_agent(folder: Path, name: str, script: str = ACTION_FROM_ARGS, **manifest_parts: str) -> Path:
    home = folder / name
    home.mkdir(parents=True, exist_ok=True)
    (home / "agent.py").write_text(textwrap.dedent(script))
    (home / "agent.toml").write_text(manifest(name, **manifest_parts))
    return home


def leaderboard(tmp_path: Path, *options: str, check: bool = True) -> subprocess.CompletedProcess:
    tracks = tmp_path / "tracks" / "main.toml"
    if not tracks.exists():
        tracks.parent.mkdir()
        tracks.write_text(TRACK.format(name="tiny"))
    result = subprocess.run(
        [sys.executable, "-m", "rlbench_server", "leaderboard", "--agents-dir", str(tmp_path / "agents")]
        + ["--tracks-file", str(tracks), "--out", str(tmp_path / "out"), *options],
        capture_output=True,
        text=True,
        timeout=300,
    )
    if check:
        assert result.returncode == 0, result.stderr
    return result


def rows(tmp_path: Path) -> list[dict]:
    return board.read_rows(tmp_path / "out")


# ---- manifests ----------------------------------------------------------------------------------


def test_per_track_arguments_come_from_the_exact_name_before_any_pattern(tmp_path):
    tracks = '[tracks]\n"ti*" = { args = ["1"] }\n"tiny" = { args = ["0", "--exact"] }\n"*" = {}\n'
    agent = load_agent(make_agent(tmp_path, "a", tracks=tracks) / "agent.toml")
    tiny, tidy, other = (load_tracks_named(tmp_path, name) for name in ("tiny", "tidy", "other"))
    assert agent.args(tiny) == ("0", "--exact") and agent.command(tiny) == ("python", "agent.py", "0", "--exact")
    assert agent.args(tidy) == ("1",) and agent.args(other) == ()
    assert all(agent.enters(track) for track in (tiny, tidy, other))


def test_a_track_entry_may_run_another_command_of_the_agent(tmp_path):
    tracks = '[tracks]\n"tiny" = { run = "python other.py --fast", args = ["1"] }\n"*" = {}\n'
    agent = load_agent(make_agent(tmp_path, "a", tracks=tracks) / "agent.toml")
    assert agent.command(load_tracks_named(tmp_path, "tiny")) == ("python", "other.py", "--fast", "1")
    assert agent.command(load_tracks_named(tmp_path, "other")) == ("python", "agent.py")
    (tmp_path / "a" / "agent.toml").write_text(manifest("a", tracks='[tracks]\n"tiny" = { run = "" }\n'))
    with pytest.raises(ValueError, match="`tracks.tiny.run` must be a non-empty command"):
        load_agent(tmp_path / "a" / "agent.toml")


def test_a_problem_file_is_named_relative_to_its_tracks_file(tmp_path):
    (tmp_path / "problems").mkdir()
    (tmp_path / "problems" / "tiger.pomdp").write_text("")
    (tmp_path / "tracks").mkdir()
    path = tmp_path / "tracks" / "t.toml"
    path.write_text(TRACK.format(name="tiny").replace("kakade-two-state-v1", "file:../problems/tiger.pomdp"))
    assert load_tracks(path)[0].problem == f"file:{tmp_path / 'problems' / 'tiger.pomdp'}"
    path.write_text(TRACK.format(name="tiny").replace("kakade-two-state-v1", "file:../problems/lion.pomdp"))
    with pytest.raises(ValueError, match="track tiny: no problem file .*lion.pomdp"):
        load_tracks(path)


def load_tracks_named(tmp_path: Path, name: str):
    path = tmp_path / f"{name}.toml"
    path.write_text(TRACK.format(name=name))
    return load_tracks(path)[0]


def test_an_agent_that_leaves_a_track_says_why(tmp_path):
    home = make_agent(tmp_path, "a", tracks='[tracks]\n"tiny" = {}\n[not-entered]\n"hard-*" = "too slow there"\n')
    agent = load_agent(home / "agent.toml")
    assert agent.why_not(load_tracks_named(tmp_path, "tiny")) is None
    assert agent.why_not(load_tracks_named(tmp_path, "hard-one")) == "too slow there"
    assert agent.why_not(load_tracks_named(tmp_path, "other")) == "no reason given in its manifest"


@pytest.mark.parametrize(
    "extra, tracks, message",
    [
        ('trakcs = ["tiny"]\n', '[tracks]\n"tiny" = {}\n', r"unknown keys \['trakcs'\]"),
        ("", '[tracks]\n"tiny" = { arguments = ["1"] }\n', r"tracks.tiny: unknown keys \['arguments'\]"),
        ("", '[tracks]\n"tiny" = { args = "1" }\n', r"`tracks.tiny.args` must be a list of strings"),
        ("", '[not-entered]\n"tiny" = 3\n', r"`not-entered` must map track names"),
        ('uses = ["../nowhere"]\n', "", r"`uses` names folders that do not exist"),
    ],
)
def test_a_manifest_with_an_unknown_or_malformed_key_is_refused_naming_it(tmp_path, extra, tracks, message):
    home = make_agent(tmp_path, "a", tracks=tracks, extra=extra)
    with pytest.raises(ValueError, match=message):
        load_agent(home / "agent.toml")


def test_an_agent_is_named_after_its_folder(tmp_path):
    home = make_agent(tmp_path, "a")
    (home / "agent.toml").write_text(manifest("b"))
    with pytest.raises(ValueError, match="`name` = 'b' must be its folder's name, 'a'"):
        load_agent(home / "agent.toml")


def test_only_the_chosen_agents_manifests_are_read_and_a_miss_lists_the_agents(tmp_path):
    make_agent(tmp_path, "good")
    (make_agent(tmp_path, "bad") / "agent.toml").write_text("this is = = not toml")
    assert [agent.name for agent in load_agents(tmp_path, ["good"])] == ["good"]
    with pytest.raises(ValueError, match="bad/agent.toml: not valid TOML"):
        load_agents(tmp_path)
    with pytest.raises(ValueError, match="no agent named gone in .*; the agents there: bad, good"):
        load_agents(tmp_path, ["gone"])


def test_the_agent_hash_follows_its_files_and_the_shared_code_it_uses_but_not_its_build_outputs(tmp_path):
    shared = tmp_path / "shared"
    shared.mkdir()
    (shared / "lib.py").write_text("X = 1\n")
    home = make_agent(tmp_path, "a", extra='uses = ["../shared"]\n')

    def agent_hash() -> str:
        return load_agent(home / "agent.toml").hash

    first = agent_hash()
    assert first.startswith("sha256:") and len(first) == 7 + 64 and agent_hash() == first
    for output in ("__pycache__/agent.cpython-311.pyc", "target/release/a", "build/a.o"):
        (home / output).parent.mkdir(parents=True, exist_ok=True)
        (home / output).write_bytes(b"built")
    assert agent_hash() == first
    assert ignored(str(home), sorted(os.listdir(home))) == {"__pycache__", "target", "build"}  # nor staged
    (shared / "lib.py").write_text("X = 2\n")
    second = agent_hash()
    assert second != first
    (home / "agent.py").write_text((home / "agent.py").read_text() + "\n# changed\n")
    assert agent_hash() not in (first, second)


# ---- tracks across files -----------------------------------------------------------------------


def test_tracks_are_found_in_any_file_by_name_or_by_the_key_the_page_shows(tmp_path):
    (tmp_path / "a.toml").write_text(TRACK.format(name="one"))
    (tmp_path / "b.toml").write_text(TRACK.format(name="two"))
    files = sorted(tmp_path.glob("*.toml"))
    assert [t.name for t in find_tracks(files, ["two", "one-v3"])] == ["two", "one"]
    with pytest.raises(ValueError, match=r"no track named 'three'; the tracks are:\n  one-v3 .*\n  two-v3 "):
        find_tracks(files, ["three"])
    (tmp_path / "c.toml").write_text(TRACK.format(name="two"))
    with pytest.raises(ValueError, match="two tracks are named 'two'"):
        find_tracks(sorted(tmp_path.glob("*.toml")), ["one"])


def test_an_unknown_track_field_is_refused(tmp_path):
    path = tmp_path / "t.toml"
    path.write_text(TRACK.format(name="tiny") + "bugdet = 5\n")
    with pytest.raises(ValueError, match=r"track tiny: unknown keys \['bugdet'\]"):
        load_tracks(path)


# ---- rows: arguments, provenance, reproduction --------------------------------------------------


def test_a_row_carries_its_arguments_provenance_episode_counts_and_a_command_that_reproduces_it(tmp_path):
    make_agent(tmp_path / "agents", "a", tracks='[tracks]\n"tiny" = { args = ["1"] }\n')
    leaderboard(tmp_path, "--seeds", "1")
    (row,) = rows(tmp_path)
    assert row["status"] == "ok" and row["args"] == ["1"]
    assert row["score"] != pytest.approx(ALWAYS_STAY)  # action 1 switches: the argument reached the agent
    assert row["agent_hash"] == load_agent(tmp_path / "agents/a/agent.toml").hash
    for field in ("git_commit", "rlbench_version", "server_version", "leaderboard_version", "python_version"):
        assert field in row
    assert row["python_version"].count(".") == 2 and row["numpy_version"] and row["started_at"].endswith("Z")
    assert row["log"] == "cells/a-1.2_tiny-v3_seed0/agent.log" and (tmp_path / "out" / row["log"]).is_file()
    command = row["command"]
    assert command.startswith(
        f"cd {shlex.quote(str(tmp_path / 'agents/a'))} && rlbench run --problem kakade-two-state-v1"
    )
    assert f"--eval-secret {row['eval_secret']}" in command and command.endswith("-- python agent.py 1")
    path = os.pathsep.join([os.path.dirname(sys.executable), os.environ["PATH"]])
    again = subprocess.run(
        command, shell=True, capture_output=True, text=True, timeout=120, env={**os.environ, "PATH": path}
    )
    assert again.returncode == 0, again.stderr
    record = json.loads(again.stdout)
    assert record["score"] == row["score"] and record["returns"] == row["returns"]
    assert record["eval_seed_commitment"] == row["eval_seed_commitment"]


def test_a_changed_agent_reruns_and_its_old_rows_stop_counting(tmp_path):
    home = make_agent(tmp_path / "agents", "a")
    leaderboard(tmp_path, "--seeds", "2")
    before = rows(tmp_path)
    assert [r["score"] for r in before] == pytest.approx([ALWAYS_STAY] * 2)
    leaderboard(tmp_path, "--seeds", "2")
    assert rows(tmp_path) == before  # unchanged: nothing reran
    (home / "agent.py").write_text(ACTION_FROM_ARGS.replace("else 0", "else 1"))
    leaderboard(tmp_path, "--seeds", "2")
    everything = rows(tmp_path)
    assert len(everything) == 4
    counted = board.current_rows(everything, load_agents(tmp_path / "agents"))
    assert [r["agent_hash"] for r in counted] == [everything[2]["agent_hash"]] * 2 != [before[0]["agent_hash"]] * 2
    assert all(r["score"] != pytest.approx(ALWAYS_STAY) for r in counted)


CRASH_ON_SEED_1 = """
import os, sys, rlbench
if os.environ["RLBENCH_SEED"] == "1" and not os.path.exists(os.path.join(sys.argv[1], "fixed")):
    sys.exit(3)
with rlbench.connect() as session:
    session.evaluate(lambda observation: 0)
"""


def fixable(tmp_path: Path) -> tuple[Path, str]:
    """A folder outside the agent that the sandbox shows it, and the track entry naming it: the
    agent is fixed from outside its files, so its hash and its cells' keys stay the same."""
    toggle = tmp_path / "toggle"
    toggle.mkdir()
    return toggle, f'[tracks]\n"tiny" = {{ args = ["{toggle}"] }}\n'


def test_rerun_failed_reruns_only_the_failed_cells_and_force_reruns_all(tmp_path):
    toggle, tracks = fixable(tmp_path)
    make_agent(tmp_path / "agents", "a", script=CRASH_ON_SEED_1, tracks=tracks)
    first = leaderboard(tmp_path, "--seeds", "3", "--workers", "1", "--readable", str(toggle))
    assert [(r["seed"], r["status"]) for r in rows(tmp_path)] == [(0, "ok"), (1, "crash"), (2, "ok")]
    assert "1 of 3 cells did not finish cleanly (1 crash):" in first.stderr
    assert "a on tiny-v3 seed 1: crash in " in first.stderr and "agent.log" in first.stderr
    (toggle / "fixed").write_text("")
    rerun = leaderboard(tmp_path, "--seeds", "3", "--rerun-failed", "--readable", str(toggle))
    assert "3 cells, 2 already recorded" in rerun.stderr
    assert len(rows(tmp_path)) == 4 and rows(tmp_path)[-1]["seed"] == 1 and rows(tmp_path)[-1]["status"] == "ok"
    leaderboard(tmp_path, "--seeds", "3", "--force", "--readable", str(toggle))
    assert len(rows(tmp_path)) == 7
    counted = board.current_rows(rows(tmp_path), load_agents(tmp_path / "agents"))
    assert len(counted) == 3 and sorted(r["seed"] for r in counted) == [0, 1, 2]


# Sees the evaluation's first start (mountain car's are random), prints it, and quits in the middle
# of the evaluation unless fixed: the agent that fails on purpose when it dislikes its episodes.
QUIT_ON_SEEING_THE_EPISODES = """
import os, sys, rlbench
seen = []

def policy(observation):
    if not seen:
        seen.append(observation)
        print("first start", list(observation), flush=True)
        if not os.path.exists(os.path.join(sys.argv[1], "fixed")):
            os._exit(3)
    return 2

with rlbench.connect() as session:
    session.evaluate(policy)
"""

MOUNTAIN_CAR_TRACK = (
    TRACK.replace('"kakade-two-state-v1"', '"mountain-car-v1"')
    .replace("best_score = 18.0", "best_score = 0.0")
    .replace("random_score = 7.0", "random_score = -200.0")
    .replace("worst_score = 0.0", "worst_score = -200.0")
)


def test_a_rerun_meets_the_same_evaluation_episodes_so_failing_on_purpose_never_redraws_them(tmp_path):
    (tmp_path / "tracks").mkdir()
    (tmp_path / "tracks" / "main.toml").write_text(MOUNTAIN_CAR_TRACK.format(name="tiny"))
    toggle, tracks = fixable(tmp_path)
    make_agent(tmp_path / "agents", "a", script=QUIT_ON_SEEING_THE_EPISODES, tracks=tracks)
    log = tmp_path / "out" / "cells" / "a-1.2_tiny-v3_seed0" / "agent.log"

    def first_start() -> str:
        return next(line for line in log.read_text().splitlines() if line.startswith("first start"))

    leaderboard(tmp_path, "--seeds", "1", "--readable", str(toggle))
    (crashed,) = rows(tmp_path)
    seen_before = first_start()
    assert crashed["status"] == "crash" and len(crashed["eval_secret"]) == 64
    (toggle / "fixed").write_text("")
    leaderboard(tmp_path, "--seeds", "1", "--rerun-failed", "--readable", str(toggle))
    rerun = rows(tmp_path)[-1]
    assert rerun["status"] == "ok" and first_start() == seen_before
    assert rerun["eval_secret"] == crashed["eval_secret"]
    leaderboard(tmp_path, "--seeds", "1", "--force", "--readable", str(toggle))
    forced = rows(tmp_path)[-1]
    assert first_start() == seen_before and (forced["score"], forced["returns"]) == (rerun["score"], rerun["returns"])
    # A new agent (another hash) is a new cell, with a secret of its own.
    (tmp_path / "agents" / "a" / "agent.py").write_text(QUIT_ON_SEEING_THE_EPISODES + "# changed\n")
    leaderboard(tmp_path, "--seeds", "1", "--readable", str(toggle))
    assert rows(tmp_path)[-1]["eval_secret"] != crashed["eval_secret"]


def test_a_fifo_in_an_agents_folder_neither_blocks_the_runner_nor_is_staged(tmp_path):
    home = make_agent(tmp_path / "agents", "a")
    before = load_agent(home / "agent.toml").hash
    os.mkfifo(home / "pipe")  # opening it to copy or hash it would wait for a writer forever
    assert load_agent(home / "agent.toml").hash == before
    result = leaderboard(tmp_path, "--seeds", "1")
    assert [r["status"] for r in rows(tmp_path)] == ["ok"], result.stderr
    stage = tmp_path / "out" / "stage" / "a-1.2"
    assert (stage / "agent.py").is_file() and not (stage / "pipe").exists()


@pytest.mark.parametrize("uses", ["../../..", "/proc", "/etc"])
def test_an_agent_cannot_have_the_runner_read_folders_outside_the_agents_folder(tmp_path, uses):
    home = make_agent(tmp_path / "agents", "a", extra=f'uses = ["{uses}"]\n')
    with pytest.raises(ValueError, match="`uses` names folders outside"):
        load_agent(home / "agent.toml")


def test_each_finished_cell_is_a_progress_line(tmp_path):
    make_agent(tmp_path / "agents", "a")
    result = leaderboard(tmp_path, "--seeds", "2", "--workers", "1")
    lines = [line for line in result.stderr.splitlines() if line.startswith("[")]
    assert len(lines) == 2
    for line in lines:
        assert line.startswith(("[1/2] a on tiny-v3 seed ", "[2/2] a on tiny-v3 seed "))
        assert f": ok score {ALWAYS_STAY:.4g} (normalised " in line and line.endswith(" s")


def test_an_agent_that_enters_no_chosen_track_is_told_why(tmp_path):
    make_agent(tmp_path / "agents", "a", tracks='[tracks]\n"other" = {}\n[not-entered]\n"tiny" = "not ready"\n')
    result = leaderboard(tmp_path)
    assert "a enters none of the chosen tracks: tiny: not ready\n" in result.stderr
    assert "0 cells" in result.stderr


def test_a_bad_dask_address_is_one_line(tmp_path):
    pytest.importorskip("distributed")
    make_agent(tmp_path / "agents", "a")
    result = leaderboard(tmp_path, "--seeds", "1", "--dask", "tcp://127.0.0.1:1", check=False)
    assert result.returncode == 1 and "Traceback" not in result.stderr
    assert "Error: cannot reach the Dask scheduler at 'tcp://127.0.0.1:1'" in result.stderr


def test_tracks_searches_every_track_file_and_a_miss_lists_them(tmp_path):
    make_agent(tmp_path / "agents", "a", tracks='[tracks]\n"*" = {}\n')
    (tmp_path / "tracks").mkdir()
    (tmp_path / "tracks" / "main.toml").write_text(TRACK.format(name="tiny"))
    (tmp_path / "tracks" / "more.toml").write_text(TRACK.format(name="extra"))
    leaderboard(tmp_path, "--tracks", "extra-v3", "--seeds", "1")
    assert [r["track"] for r in rows(tmp_path)] == ["extra"]
    missing = leaderboard(tmp_path, "--tracks", "nope", check=False)
    assert missing.returncode == 1 and "no track named 'nope'; the tracks are:" in missing.stderr
    assert "tiny-v3" in missing.stderr and "extra-v3" in missing.stderr


def test_json_output_holds_each_tracks_ranking(tmp_path):
    make_agent(tmp_path / "agents", "a")
    result = leaderboard(tmp_path, "--seeds", "1", "--json")
    summary = json.loads(result.stdout)
    (track,) = summary["tracks"]
    assert track["track"] == "tiny-v3" and track["entries"][0]["agent"] == "a"
    assert summary["failures"] == [] and summary["page"].endswith("index.html")


def rlbench(*arguments: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "rlbench_server", *arguments], capture_output=True, text=True, timeout=120, cwd=ROOT
    )


def test_rlbench_tracks_and_agents_list_the_repositorys_tracks_and_agents():
    tracks = rlbench("tracks", "--json")
    assert tracks.returncode == 0, tracks.stderr
    keys = {t["key"] for t in json.loads(tracks.stdout)}
    assert {"two-state-explicit-v2", "ci-two-state-reset-v2"} <= keys
    agents = rlbench("agents", "--json")
    assert agents.returncode == 0, agents.stderr
    listing = json.loads(agents.stdout)
    assert listing["faults"] == []
    by_name = {agent["name"]: agent for agent in listing["agents"]}
    assert "two-state-explicit-v2" in by_name["value-iteration"]["enters"]
    assert all(agent["enters"] for agent in by_name.values()), [n for n, a in by_name.items() if not a["enters"]]
    text = rlbench("agents")
    assert "random" in text.stdout and "enters two-state-reset-v2" in text.stdout
