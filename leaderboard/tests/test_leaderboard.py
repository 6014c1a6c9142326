"""`rlbench leaderboard`: manifests, tracks, isolation, failure rows, resumption, Dask, output.

The statistics, the rank rule, the figures and the page from synthetic rows: test_report.py."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from rlbench_leaderboard import check_page, report
from rlbench_leaderboard import engine as board
from rlbench_leaderboard.manifest import load_agent, load_agents, load_tracks
from rlbench_server import runner
from rlbench_server.config import SessionConfig

ROOT = Path(__file__).resolve().parents[2]
GAMMA, HORIZON = 0.9, 100
ALWAYS_STAY_TWO_STATE = (1 - GAMMA**HORIZON) / (1 - GAMMA)

TRACK = """
format = 1
[[track]]
name = "tiny"
version = 3
problem = "kakade-two-state-v1"
access = "reset"
budget = {budget}
episodes = 3
seeds = 5
time_limit_s = {time_limit}
memory_mb = 2048
random_score = 7.0
best_score = 18.0
worst_score = 0.0
"""

STAY = """
import rlbench
with rlbench.connect() as session:
    session.evaluate(lambda observation: 0)
"""


def make_agent(folder: Path, name: str, script: str, build: str = "") -> Path:
    """An agent package holding one Python script and its manifest."""
    home = folder / name
    home.mkdir(parents=True)
    (home / "agent.py").write_text(textwrap.dedent(script))
    (home / "agent.toml").write_text(
        f'name = "{name}"\nversion = "1.2"\nlanguage = "python"\nbuild = "{build}"\n'
        f'run = "python agent.py"\naccess = ["reset"]\ntracks = ["tiny"]\n'
    )
    return home


@pytest.fixture
def arena(tmp_path):
    """arena(budget=..., time_limit=...) -> (agents folder, tracks file, out folder)."""

    def _arena(budget: int = 50, time_limit: float = 60):
        tracks = tmp_path / "tracks.toml"
        tracks.write_text(TRACK.format(budget=budget, time_limit=time_limit))
        return tmp_path / "agents", tracks, tmp_path / "out"

    return _arena


def run_board(agents: Path, tracks: Path, out: Path, *options: str, **popen) -> subprocess.Popen:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "rlbench_server",
            "leaderboard",
            "--agents-dir",
            str(agents),
            "--tracks-file",
            str(tracks),
            "--out",
            str(out),
            *options,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **popen,
    )


def rows_of(agents, tracks, out, *options) -> list[dict]:
    process = run_board(agents, tracks, out, *options)
    stdout, stderr = process.communicate(timeout=300)
    assert process.returncode == 0, stderr
    return board.read_rows(out)


# ---- manifests and tracks ----------------------------------------------------------------


def test_every_agent_in_the_repository_has_a_valid_manifest():
    agents = load_agents(ROOT / "agents")
    assert {"random", "value-iteration", "reinforce-c"} <= {agent.name for agent in agents}
    for agent in agents:
        assert agent.version and agent.language and agent.run and agent.access


@pytest.mark.parametrize("name", ["full", "ci"])
def test_each_track_file_loads_and_every_track_has_enough_seeds(name):
    tracks = load_tracks(ROOT / f"leaderboard/tracks/{name}.toml")
    assert len(tracks) >= 3 and all(track.seeds >= 5 for track in tracks)
    assert len({track.key for track in tracks}) == len(tracks)


def test_a_track_with_too_few_seeds_is_refused(tmp_path):
    path = tmp_path / "tracks.toml"
    path.write_text(TRACK.format(budget=5, time_limit=5).replace("seeds = 5", "seeds = 2"))
    with pytest.raises(ValueError, match="at least 5"):
        load_tracks(path)


def test_a_manifest_without_a_run_command_names_the_field(tmp_path):
    (tmp_path / "agent.toml").write_text('name = "x"\nversion = "1"\nlanguage = "c"\naccess = ["reset"]\n')
    with pytest.raises(ValueError, match="`run`"):
        load_agent(tmp_path / "agent.toml")


PYPROJECT = '[project]\nname = "agent"\nversion = "2.1"\n'
CARGO = '[package]\nname = "agent"\nversion = "0.3.0"\nedition = "2021"\n'
MANIFEST = 'name = "agent"\nlanguage = "any"\nrun = "./agent"\naccess = ["reset"]\n'


def agent_folder(parent: Path, manifest: str, files: dict[str, str] | None = None) -> Path:
    """`parent/agent/`, named as its manifest says, holding `agent.toml` and `files` ({name: text});
    returns the manifest's path."""
    folder = parent / "agent"
    folder.mkdir(parents=True)
    for name, text in {"agent.toml": manifest, **(files or {})}.items():
        (folder / name).write_text(text)
    return folder / "agent.toml"


def test_the_version_is_the_package_files_else_the_manifests(tmp_path):
    python = agent_folder(tmp_path / "python", MANIFEST, {"pyproject.toml": PYPROJECT})
    rust = agent_folder(tmp_path / "rust", MANIFEST, {"Cargo.toml": CARGO})
    both = agent_folder(tmp_path / "both", MANIFEST, {"pyproject.toml": PYPROJECT, "Cargo.toml": CARGO})
    neither = agent_folder(tmp_path / "c", MANIFEST + 'version = "1.0.0"\n')
    assert [load_agent(path).version for path in (python, rust, both, neither)] == ["2.1", "0.3.0", "2.1", "1.0.0"]


@pytest.mark.parametrize("package_file, text", [("pyproject.toml", PYPROJECT), ("Cargo.toml", CARGO)])
def test_a_version_in_the_manifest_beside_a_package_file_is_refused_naming_both(tmp_path, package_file, text):
    manifest = agent_folder(tmp_path / "agent", MANIFEST + 'version = "2.1"\n', {package_file: text})
    with pytest.raises(ValueError) as refused:
        load_agent(manifest)
    assert str(manifest) in str(refused.value) and str(manifest.parent / package_file) in str(refused.value)


def test_an_agent_without_a_version_is_refused_naming_where_it_belongs(tmp_path):
    with pytest.raises(ValueError, match="agent.toml: missing `version`"):
        load_agent(agent_folder(tmp_path / "c", MANIFEST))
    dynamic = '[project]\nname = "agent"\ndynamic = ["version"]\n'
    with pytest.raises(ValueError, match=r"pyproject.toml: missing `\[project\].version`"):
        load_agent(agent_folder(tmp_path / "python", MANIFEST, {"pyproject.toml": dynamic}))
    inherited = '[package]\nname = "agent"\nversion.workspace = true\n'
    with pytest.raises(ValueError, match=r"Cargo.toml: `\[package\].version` = \{'workspace': True\}"):
        load_agent(agent_folder(tmp_path / "rust", MANIFEST, {"Cargo.toml": inherited}))


def test_the_grid_holds_each_entered_track_for_each_seed(arena):
    agents, tracks, _ = arena()
    make_agent(agents, "stay", STAY)
    cells = board.grid(load_agents(agents), load_tracks(tracks))
    assert [cell.seed for cell in cells] == [0, 1, 2, 3, 4]


# ---- one cell, in isolation --------------------------------------------------------------


def test_a_clean_run_is_an_ok_row_with_everything_a_record_needs(arena):
    agents, tracks, out = arena()
    make_agent(agents, "stay", STAY)
    rows = rows_of(agents, tracks, out, "--seeds", "1")
    assert len(rows) == 1
    row = rows[0]
    assert row["status"] == "ok" and row["score"] == pytest.approx(ALWAYS_STAY_TWO_STATE, rel=1e-12)
    assert row["normalised_score"] == pytest.approx((ALWAYS_STAY_TWO_STATE - 7) / 11, rel=1e-12)
    for field, value in {
        "agent": "stay",
        "agent_version": "1.2",
        "language": "python",
        "track": "tiny",
        "track_version": 3,
        "seed": 0,
        "problem_id": "kakade-two-state",
        "problem_version": 1,
        "access": "reset",
        "protocol_version": 1,
        "budget": 50,
        "samples_used": 0,
    }.items():
        assert row[field] == value, field
    assert len(row["returns"]) == 3 and row["hostname"] and row["wall_time_s"] > 0
    assert row["eval_seed_commitment"].startswith("sha256:") and len(row["eval_secret"]) == 64


def test_the_agent_environment_holds_no_secret(arena):
    agents, tracks, out = arena()
    make_agent(
        agents,
        "snoop",
        """
        import json, os, rlbench
        print("ENVIRONMENT", json.dumps(dict(os.environ)))
        with rlbench.connect() as session:
            session.evaluate(lambda observation: 0)
    """,
    )
    row = rows_of(agents, tracks, out, "--seeds", "1")[0]
    log = next((out / "cells").glob("snoop-*/agent.log")).read_text()
    environment = json.loads(log.split("ENVIRONMENT ", 1)[1].splitlines()[0])
    assert row["eval_secret"] not in log
    assert set(environment) <= {
        "PATH",
        "HOME",
        "LANG",
        "LC_ALL",
        "LC_CTYPE",
        "TMPDIR",
        "PWD",
        "PYTHONPATH",
        "RLBENCH_ADDRESS",
        "RLBENCH_ACCESS",
        "RLBENCH_SEED",
    }
    command = runner.server_command(
        "p", "reset", {}, SessionConfig(eval_secret=bytes.fromhex(row["eval_secret"])), 5, 6
    )
    assert row["eval_secret"] not in " ".join(command) and "--eval-secret-fd" in command


def test_a_python_agent_runs_its_staged_package_not_its_folder_or_an_installed_copy(arena, tmp_path):
    """The package is named as the installed random agent's, and its folder changes after staging:
    the cell must run the staged copy of its own src/ all the same."""
    agents, tracks, _ = arena()
    package = agents / "shadow/src/rlbench_agent_random"
    package.mkdir(parents=True)
    (package / "__init__.py").write_text("")
    main = package / "__main__.py"
    main.write_text(f'print("FROM THE STAGE")\n{textwrap.dedent(STAY)}')
    (agents / "shadow/agent.toml").write_text(
        'name = "shadow"\nversion = "1"\nlanguage = "python"\nrun = "python -m rlbench_agent_random"\n'
        'access = ["reset"]\ntracks = ["tiny"]\n'
    )
    (cell,) = board.grid(load_agents(agents), load_tracks(tracks), seeds=1)
    arena = board.Arena(tmp_path / "out")
    assert board.build_agents([cell.agent], arena) == {}
    main.write_text('raise SystemExit("the original folder ran, not its staged copy")\n')
    row = board.run_cell(cell, arena)
    log = (arena.out / board.CELL_FOLDER / cell.label / "agent.log").read_text()
    assert row["status"] == "ok" and row["score"] == pytest.approx(ALWAYS_STAY_TWO_STATE), log
    assert "FROM THE STAGE" in log and "random agent" not in log


def test_a_crashing_agent_is_a_crash_row(arena):
    agents, tracks, out = arena()
    make_agent(agents, "crasher", "raise SystemExit(3)\n")
    rows = rows_of(agents, tracks, out, "--seeds", "2")
    assert [row["status"] for row in rows] == ["crash", "crash"] and "code 3" in rows[0]["detail"]
    assert rows[0]["score"] is None
    entry = report.per_track(rows, load_tracks(tracks)[0])[0]
    assert entry.iqm == (0.0 - 7.0) / 11 and entry.runs_ok == 0 and entry.runs == 2  # counted at the floor


def test_an_agent_that_does_not_build_is_a_row_too(arena):
    agents, tracks, out = arena()
    make_agent(agents, "broken", STAY, build="exit 7")
    rows = rows_of(agents, tracks, out, "--seeds", "1")
    assert rows[0]["status"] == "build_failed" and "code 7" in rows[0]["detail"]


def test_an_agent_past_its_budget_is_refused_and_recorded_so(arena):
    agents, tracks, out = arena(budget=5)
    make_agent(
        agents,
        "greedy",
        """
        import rlbench
        with rlbench.connect() as session:
            session.reset()
            for _ in range(10):
                try:
                    session.step(0)
                except rlbench.BudgetExhausted:
                    pass
            session.evaluate(lambda observation: 0)
    """,
    )
    row = rows_of(agents, tracks, out, "--seeds", "1")[0]
    assert row["status"] == "over_budget" and row["budget_refusals"] == 6 and row["samples_used"] == 5


def test_an_agent_past_its_time_limit_is_a_timeout_row(arena):
    agents, tracks, out = arena(time_limit=1)
    make_agent(agents, "sleeper", "import time\ntime.sleep(600)\n")
    started = time.monotonic()
    row = rows_of(agents, tracks, out, "--seeds", "1")[0]
    # Killed at its 1 s limit, not after its 600 s sleep; the slack is for staging on a loaded machine.
    assert row["status"] == "timeout" and time.monotonic() - started < 120


def test_a_forged_score_changes_nothing(arena):
    agents, tracks, out = arena()
    make_agent(
        agents,
        "forger",
        """
        import json, sys, rlbench
        fake = {"status": "complete", "score": 1e9, "returns": [1e9] * 3}
        print(json.dumps(fake)); print(json.dumps(fake), file=sys.stderr)
        with rlbench.connect() as session:
            session.evaluate(lambda observation: 0)
        print(json.dumps(fake))
    """,
    )
    row = rows_of(agents, tracks, out, "--seeds", "1")[0]
    assert row["status"] == "ok" and row["score"] == pytest.approx(ALWAYS_STAY_TWO_STATE, rel=1e-12)


# ---- resumption and parallelism --------------------------------------------------------------


def test_a_killed_leaderboard_resumes_without_running_a_recorded_cell_twice(arena):
    agents, tracks, out = arena()
    make_agent(
        agents,
        "counted",
        """
        import time, rlbench
        print("ran at", time.time())
        time.sleep(0.5)
        with rlbench.connect() as session:
            session.evaluate(lambda observation: 0)
    """,
    )
    process = run_board(agents, tracks, out, "--workers", "1", start_new_session=True)
    deadline = time.monotonic() + 120
    while len(board.read_rows(out)) < 2 and time.monotonic() < deadline:
        time.sleep(0.1)
    os.killpg(process.pid, signal.SIGKILL)
    process.communicate(timeout=30)
    with open(out / board.RESULTS_FILE, "a") as results:
        results.write('{"agent": "counted", "cut sh')  # a row a kill cut short
    before = board.read_rows(out)
    assert 2 <= len(before) < 5
    logs = {row["seed"]: next((out / "cells").glob(f"*_seed{row['seed']}/agent.log")).read_text() for row in before}
    after = rows_of(agents, tracks, out, "--workers", "1")
    assert len(after) == 5 and len({board.row_key(row) for row in after}) == 5
    assert after[: len(before)] == before
    for seed, log in logs.items():  # recorded cells never ran again
        assert next((out / "cells").glob(f"*_seed{seed}/agent.log")).read_text() == log
    rerun = rows_of(agents, tracks, out)
    assert rerun == after  # nothing left to run


def test_dask_gives_the_records_local_workers_give(arena, tmp_path):
    distributed = pytest.importorskip("distributed")
    agents, tracks, out = arena()
    make_agent(agents, "random", (ROOT / "agents/random/src/rlbench_agent_random/__main__.py").read_text())
    cells = board.grid(load_agents(agents), load_tracks(tracks))
    local = board.run_grid(cells, board.Arena(tmp_path / "local"), workers=2)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        remote = board.run_grid(cells, board.Arena(tmp_path / "dask"), dask_address=cluster.scheduler_address)

    def essence(rows):  # the deterministic part: two-state's dynamics are deterministic
        return sorted((r["seed"], r["status"], r["score"], tuple(r["returns"])) for r in rows)

    assert len(local) == 5 and essence(local) == essence(remote)
    assert len({r["score"] for r in local}) > 1  # the seeds really did differ


# ---- output ---------------------------------------------------------------------------------------


def test_the_markdown_and_the_page_hold_a_table_per_track(arena):
    agents, tracks, out = arena()
    make_agent(agents, "stay", STAY)
    make_agent(agents, "crasher", "raise SystemExit(1)\n")
    rows = rows_of(agents, tracks, out, "--seeds", "2")
    text = (out / "leaderboard.md").read_text()
    assert "## tiny-v3" in text and "| 1 | stay 1.2 (python) |" in text and "crash" in text
    page = (out / "index.html").read_text()
    assert page.count("<table>") == 5  # across tracks, the track, the agents, the failures, the cost
    assert '<img src="figures/track-tiny-v3.svg"' in page and (out / "figures/track-tiny-v3.svg").is_file()
    assert "://" not in page  # no network dependencies
    assert report.per_track(rows, load_tracks(tracks)[0])[0].runs_ok == 2


def test_checkpoints_become_learning_curves(arena):
    agents, tracks, out = arena(budget=10 * 101)  # one checkpoint: ten episodes of a start and 100 steps
    make_agent(
        agents,
        "learner",
        """
        import rlbench
        with rlbench.connect() as session:
            session.evaluate(lambda observation: 0, checkpoint=True)
            session.evaluate(lambda observation: 1 if observation == 0 else 0)  # the optimum
    """,
    )
    row = rows_of(agents, tracks, out, "--seeds", "1")[0]
    assert [c["samples_used"] for c in row["checkpoints"]] == [10 * 101]
    assert row["checkpoints"][0]["normalised_score"] == pytest.approx((ALWAYS_STAY_TWO_STATE - 7) / 11, rel=1e-12)
    curve = report.learning_curves([row], load_tracks(tracks)[0])["learner"]
    at_checkpoint, final = (ALWAYS_STAY_TWO_STATE - 7) / 11, row["normalised_score"]
    assert curve == [  # one seed: its band is the point
        pytest.approx((1010.0, at_checkpoint, at_checkpoint, at_checkpoint)),
        pytest.approx((1010.0, final, final, final)),
    ]
    assert "Learning curves" in (out / "index.html").read_text() and (out / "figures/curves-tiny-v3.svg").is_file()


def test_headless_chromium_renders_the_page(arena):
    agents, tracks, out = arena()
    make_agent(agents, "stay", STAY)
    rows_of(agents, tracks, out, "--seeds", "2")
    assert check_page.main(out / "index.html") == 0
    assert check_page.png_size(out / "screenshot.png") == (1200, 1600)
    gutted = (out / "index.html").read_text().replace("<table>", "<div>")
    assert check_page.problems(gutted, (out / "index.html").read_text())  # a page without tables fails


# ---- the command ------------------------------------------------------------------------------------


def test_rlbench_leaderboard_is_this_packages_command_and_the_server_imports_none_of_it():
    from rlbench_server import cli

    assert "leaderboard" not in cli.main.commands  # it comes in through the rlbench.commands entry point
    usage = subprocess.run(
        [sys.executable, "-m", "rlbench_server", "leaderboard", "--help"], capture_output=True, text=True, check=True
    )
    assert "--tracks-file" in usage.stdout
    every_server_module = """
import importlib, pkgutil, sys
import rlbench_server
for module in pkgutil.iter_modules(rlbench_server.__path__):
    if module.name != "__main__":
        importlib.import_module(f"rlbench_server.{module.name}")
print(sorted(name for name in sys.modules if name.startswith("rlbench_leaderboard")))
"""
    imported = subprocess.run([sys.executable, "-c", every_server_module], capture_output=True, text=True, check=True)
    assert imported.stdout == "[]\n"
