"""The client conformance runner (README.md in this folder).

It starts a problem server per scenario, drives a client's testee through the scenario's
commands, and compares every answer with the Python reference testee's on an identical server.

    python tests/conformance/runner.py --testee clients/c/build/rlb-conformance --transport ipc
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import shlex
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
SCENARIOS = json.loads((HERE / "scenarios.json").read_text())
REFERENCE = [sys.executable, str(HERE / "python_testee.py")]
TRANSPORTS = ("pipe", "ipc", "tcp")
SERVER_SEED, EVAL_SECRET = "11", "c0ffee" * 5
TIME_LIMIT = 120.0


@dataclass
class Mismatch:
    scenario: str
    line: int
    command: str
    expected: object
    got: object

    def __str__(self) -> str:
        return f"{self.scenario} line {self.line} `{self.command}`: expected {self.expected}, got {self.got}"


def server_command(scenario: dict, *extra: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "rlbench_server",
        "serve",
        scenario["problem"],
        "--seed",
        SERVER_SEED,
        "--eval-secret",
        EVAL_SECRET,
        *scenario["server"],
        *extra,
    ]


@functools.cache
def keys_for_tcp(folder: Path) -> tuple[dict[str, str], tuple[str, ...]]:
    """CURVE keys for the tcp transport, made once per folder: the client's variables and the server's options."""
    from rlbench_server.zmq_server import create_key_pair

    server = create_key_pair(str(folder / "server"), "server")
    client = create_key_pair(str(folder / "clients"), "testee")
    variables = {"RLBENCH_SERVER_KEY": server.public, "RLBENCH_CLIENT_KEY": client.secret}
    return variables, ("--curve-secret", server.secret_file, "--authorized-keys", str(folder / "clients"))


def _answers(output: str, commands: list[str]) -> list[object]:
    lines = output.splitlines()
    answers = []
    for line in lines:
        try:
            answers.append(json.loads(line))
        except json.JSONDecodeError:
            answers.append({"unparsable": line})
    return answers + [{"missing": True}] * (len(commands) - len(answers))


def run_testee(testee: list[str], scenario: dict, transport: str, scratch: Path) -> list[object]:
    """The testee's answer to each of the scenario's commands, over a fresh server."""
    commands = [line.split(" !")[0] for line in scenario["commands"]]
    stdin = "".join(f"{command}\n" for command in commands)
    environment = dict(os.environ)
    if transport == "pipe":
        to_server_read, to_server_write = os.pipe()
        to_client_read, to_client_write = os.pipe()
        server = subprocess.Popen(server_command(scenario), stdin=to_server_read, stdout=to_client_write)
        environment["RLBENCH_ADDRESS"] = f"fd:{to_client_read},{to_server_write}"
        try:
            client = subprocess.run(
                testee,
                input=stdin,
                capture_output=True,
                text=True,
                env=environment,
                pass_fds=(to_client_read, to_server_write),
                timeout=TIME_LIMIT,
            )
        finally:
            for fd in (to_server_read, to_server_write, to_client_read, to_client_write):
                os.close(fd)
            server.wait(timeout=30)
    else:
        extra = ["--listen", f"ipc://{scratch}/{scenario['name']}.sock"]
        if transport == "tcp":
            variables, options = keys_for_tcp(scratch / "keys")
            extra = ["--listen", "tcp://127.0.0.1:*", *options]
            environment.update(variables)
        server = subprocess.Popen(server_command(scenario, *extra), stdout=subprocess.PIPE, text=True)
        try:
            environment["RLBENCH_ADDRESS"] = server.stdout.readline().strip()
            client = subprocess.run(
                testee, input=stdin, capture_output=True, text=True, env=environment, timeout=TIME_LIMIT
            )
        finally:
            server.terminate()
            server.wait(timeout=30)
    if client.returncode != 0:
        return [{"testee_exit": client.returncode, "stderr": client.stderr[-2000:]}] * len(commands)
    return _answers(client.stdout, commands)


def expectation_failures(scenario: dict, answers: list[object]) -> list[Mismatch]:
    """Where the reference itself breaks a `!code` (or an implied success) of the scenario."""
    failures = []
    for number, (line, answer) in enumerate(zip(scenario["commands"], answers), start=1):
        command, _, code = line.partition(" !")
        expected = {"error": code} if code else "ok"
        got_code = answer.get("error") if isinstance(answer, dict) else None
        if (code and got_code != code) or (not code and not (isinstance(answer, dict) and "ok" in answer)):
            failures.append(Mismatch(scenario["name"], number, command, expected, answer))
    return failures


@functools.cache
def reference_answers(name: str, transport: str) -> tuple:
    """The Python reference's answers to one scenario (run once per process and transport)."""
    with tempfile.TemporaryDirectory(prefix="rlbench-conformance-") as scratch:
        scenario = next(s for s in SCENARIOS if s["name"] == name)
        return tuple(run_testee(REFERENCE, scenario, transport, Path(scratch)))


def check(testee: list[str], transport: str, names: list[str] | None = None) -> list[Mismatch]:
    """Every mismatch between `testee` and the reference over `transport` (empty: conformant)."""
    mismatches = []
    with tempfile.TemporaryDirectory(prefix="rlbench-conformance-") as scratch:
        scratch = Path(scratch)
        for scenario in SCENARIOS:
            if names and scenario["name"] not in names:
                continue
            reference = list(reference_answers(scenario["name"], transport))
            mismatches += expectation_failures(scenario, reference)
            answers = run_testee(testee, scenario, transport, scratch) if testee != REFERENCE else reference
            for number, (line, want, got) in enumerate(zip(scenario["commands"], reference, answers), start=1):
                if want != got:
                    mismatches.append(Mismatch(scenario["name"], number, line, want, got))
    return mismatches


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--testee", default=None, help="The testee's command line (default: the Python reference).")
    parser.add_argument("--transport", choices=TRANSPORTS, default="pipe")
    parser.add_argument("--scenario", action="append", help="Run only this scenario (repeatable).")
    arguments = parser.parse_args()
    testee = shlex.split(arguments.testee) if arguments.testee else REFERENCE
    mismatches = check(testee, arguments.transport, arguments.scenario)
    for mismatch in mismatches:
        print(f"MISMATCH {mismatch}")
    count = sum(1 for s in SCENARIOS if not arguments.scenario or s["name"] in arguments.scenario)
    print(
        f"{count} scenarios over {arguments.transport}: {'conformant' if not mismatches else f'{len(mismatches)} mismatches'}"
    )
    sys.exit(1 if mismatches else 0)


if __name__ == "__main__":
    main()
