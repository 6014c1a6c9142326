"""The `rlbench` command line: list, info, check, serve, run and keygen, and the subcommands that
installed packages add under the `rlbench.commands` entry-point group (the leaderboard's)."""

from __future__ import annotations

import contextlib
import functools
import inspect
import json
import logging
import math
import os
import signal
import sys
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path

import click

from rlbench.protocol.access import ACCESS_MODELS, derivable_from, includes
from rlbench.protocol.spaces import Box, Discrete
from rlbench.protocol.wire import MAX_FRAME_BYTES, StreamTransport
from rlbench.zmq_transport import CLIENT_KEY_VARIABLE, SERVER_KEY_VARIABLE
from rlbench_server import registry, runner, sandbox
from rlbench_server.config import MIN_FRAME_BYTES, SessionConfig
from rlbench_server.evaluation import check_reply_limits
from rlbench_server.ladder import Hosted
from rlbench_server.problem import Problem
from rlbench_server.sandbox import Limits, make_non_dumpable
from rlbench_server.serve import send_record, serve_stream, write_record

ACCESS_CHOICE = click.Choice(ACCESS_MODELS)


def _parse_kwargs(context, parameter, text: str | None) -> dict:
    if text is None:
        return {}
    try:
        kwargs = json.loads(text)
    except json.JSONDecodeError as error:
        raise click.BadParameter(f"not JSON: {error}") from None
    if not isinstance(kwargs, dict):
        raise click.BadParameter("expected a JSON object, e.g. '{\"n\": 20}'")
    return kwargs


KWARGS_OPTION = click.option(
    "--kwargs",
    "kwargs",
    callback=_parse_kwargs,
    default=None,
    metavar="JSON",
    help="Keyword arguments of the problem, as a JSON object: '{\"n\": 20}'.",
)


def _session_options(function):
    """The server-side settings shared by `serve` and `run`, handed on as one `config`."""
    options = [
        KWARGS_OPTION,
        click.option(
            "--budget",
            type=click.IntRange(min=0),
            default=100_000,
            show_default=True,
            help="Samples the session may draw (starts, samples, resets and steps; checkpoint steps too).",
        ),
        click.option(
            "--episodes",
            type=click.IntRange(min=1),
            default=100,
            show_default=True,
            help="Evaluation episodes (under trace: blocks of the life).",
        ),
        click.option(
            "--seed",
            type=click.IntRange(min=0),
            default=None,
            help="Seed of the server's own randomness (and RLBENCH_SEED for the agent).",
        ),
        click.option(
            "--eval-secret",
            default=None,
            metavar="HEX",
            help="Fix the evaluation secret (reproducible scores); by default it is random. Any process "
            "of your uid can read a command line: `rlbench run` hands it to its server by a pipe.",
        ),
        click.option(
            "--max-frame",
            type=click.IntRange(min=MIN_FRAME_BYTES, max=MAX_FRAME_BYTES),
            default=MAX_FRAME_BYTES,
            show_default=True,
            help="Largest request the server reads, in bytes; past it the connection is dropped.",
        ),
        click.option(
            "--max-reply",
            type=click.IntRange(min=MIN_FRAME_BYTES, max=MAX_FRAME_BYTES),
            default=MAX_FRAME_BYTES,
            show_default=True,
            help="Largest reply the server sends, in bytes; a call whose reply would be larger is "
            "refused with limit_exceeded and changes nothing.",
        ),
        click.option(
            "--max-batch",
            type=click.IntRange(min=1),
            default=SessionConfig.max_batch,
            show_default=True,
            help="Most items in one batched call (start, sample, reset, step); more get limit_exceeded.",
        ),
        click.option(
            "--max-checkpoints",
            type=click.IntRange(min=0),
            default=SessionConfig.max_checkpoints,
            show_default=True,
            help="Most checkpoint evaluations a session may ask for.",
        ),
        click.option(
            "--checkpoint-episodes",
            type=click.IntRange(min=1),
            default=SessionConfig.checkpoint_episodes,
            show_default=True,
            help="Episodes of one checkpoint evaluation (each step costs one sample).",
        ),
    ]

    @functools.wraps(function)
    def with_config(
        *args,
        budget,
        episodes,
        seed,
        eval_secret,
        max_frame,
        max_reply,
        max_batch,
        max_checkpoints,
        checkpoint_episodes,
        **rest,
    ):
        config = SessionConfig(
            budget=budget,
            evaluation_episodes=episodes,
            seed=seed,
            max_frame=max_frame,
            max_reply=max_reply,
            max_batch=max_batch,
            max_checkpoints=max_checkpoints,
            checkpoint_episodes=checkpoint_episodes,
        )
        if eval_secret is not None:
            config.eval_secret = _secret(eval_secret)
        return function(*args, config=config, **rest)

    for option in reversed(options):
        with_config = option(with_config)
    return with_config


def _make(name: str, kwargs: dict) -> Problem:
    try:
        return registry.make(name, **kwargs)
    except KeyError as error:
        raise click.BadParameter(
            f"{error.args[0]} (`rlbench list` shows the installed ones)", param_hint="PROBLEM"
        ) from None
    except (TypeError, ValueError, OSError) as error:
        raise click.BadParameter(f"cannot make {name}: {error}", param_hint="PROBLEM") from None


def _summary(problem_type: type) -> str:
    doc = inspect.getdoc(problem_type) or ""
    return doc.splitlines()[0] if doc else ""


def _require_access(problem: Problem, access: str | None) -> None:
    if access is not None and not includes(problem.richest_access, access):
        raise click.BadParameter(
            f"{problem.name()} is written at {problem.richest_access}; it cannot offer {access}", param_hint="--access"
        )


COMMAND_GROUP = "rlbench.commands"
"""Entry points of this group name click commands that installed packages add to `rlbench`."""


class _Commands(click.Group):
    """The built-in commands and the installed ones, each installed one imported only when used.
    A built-in command wins over an installed one of the same name."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted({*super().list_commands(ctx), *_installed_commands()})

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        command = super().get_command(ctx, cmd_name)
        if command is None and (entry := _installed_commands().get(cmd_name)) is not None:
            try:
                command = entry.load()
            except Exception as error:  # a broken plugin must not take `rlbench --help` down with it
                command = _unloadable(cmd_name, entry, error)
        return command


def _unloadable(name: str, entry: EntryPoint, error: Exception) -> click.Command:
    """A stand-in for an installed command that fails to import: using it says why, in one line."""
    why = f"the command {name!r} ({entry.value}) does not load: {type(error).__name__}: {error}"

    def fail(args: tuple[str, ...]) -> None:
        raise click.ClickException(why)

    return click.Command(
        name,
        callback=fail,
        help=why,
        params=[click.Argument(["args"], nargs=-1, type=click.UNPROCESSED)],
        context_settings={"ignore_unknown_options": True},
    )


def _installed_commands() -> dict[str, EntryPoint]:
    return {entry.name: entry for entry in entry_points(group=COMMAND_GROUP)}


@click.group(cls=_Commands)
def main():
    """rlbench: benchmarks for learning decisions, served over pipes (protocol/SPEC.md)."""


@main.command("list")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON array.")
def list_problems(as_json):
    """The installed problems, their versions and richest access models."""
    rows = [
        {
            "name": name,
            "id": cls.id,
            "version": cls.version,
            "richest_access": cls.richest_access,
            "access": list(derivable_from(cls.richest_access)),
            "summary": _summary(cls),
        }
        for name, cls in registry.problem_classes().items()
    ]
    if as_json:
        click.echo(json.dumps({"problems": rows, "sources": registry.sources()}, indent=2))
        return
    width = max((len(str(row["name"])) for row in rows), default=4)
    for row in rows:
        click.echo(f"{row['name']:<{width}}  {row['richest_access']:<17}  {row['summary']}")
    for source in registry.sources():
        click.echo(f"{source + ':...':<{width}}  (problem source)")


@main.command()
@click.argument("problem")
@KWARGS_OPTION
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of the spec sheet.")
def info(problem, kwargs, as_json):
    """A problem's spec sheet, spaces and access models."""
    instance = _make(problem, kwargs)
    spaces = {name: _space_text(getattr(instance, f"{name}_space")) for name in ("observation", "action", "state")}
    access = list(derivable_from(instance.richest_access))
    details = {
        "name": instance.name(),
        "id": instance.id,
        "version": instance.version,
        "kwargs": instance.kwargs,
        "richest_access": instance.richest_access,
        "access": access,
        "summary": getattr(instance, "summary", None) or _summary(type(instance)),
        "spaces": spaces,
        "discount": instance.discount,
        "horizon": instance.horizon,
        "reward_range": [r if math.isfinite(r) else str(r) for r in instance.reward_range],  # JSON has no inf
    }
    if as_json:
        click.echo(json.dumps(details | {"spec": inspect.getdoc(type(instance))}, indent=2))
        return
    click.echo(f"{details['name']}: {details['summary']}")
    click.echo(f"access models: {', '.join(access)} (richest: {instance.richest_access})")
    for name, text in spaces.items():
        click.echo(f"{name} space: {text}")
    click.echo(f"discount {instance.discount}, horizon {instance.horizon}, reward range {details['reward_range']}")
    click.echo("")
    click.echo(inspect.getdoc(type(instance)) or "")


def _space_text(space) -> str:
    if space is None:
        return "none: the state stays hidden"
    if isinstance(space, Discrete):
        return f"Discrete({space.n})" if not space.start else f"Discrete({space.n}, start={space.start})"
    if isinstance(space, Box):
        if space.low.size > 8:
            return f"Box(shape={space.shape}, dtype={space.dtype})"
        return f"Box(low={space.low.tolist()}, high={space.high.tolist()}, dtype={space.dtype})"
    return repr(space)


@main.command()
@click.argument("problem")
@KWARGS_OPTION
@click.option("--json", "as_json", is_flag=True, help="Print the outcomes as JSON.")
def check(problem, kwargs, as_json):
    """Run the named checks on PROBLEM; exit 1 if any fails."""
    from rlbench_server.check import run_checks

    outcomes = run_checks(_make(problem, kwargs))
    if as_json:
        click.echo(json.dumps([vars(outcome) for outcome in outcomes], indent=2))
    else:
        for outcome in outcomes:
            click.echo(
                f"{'pass' if outcome.passed else 'FAIL'}  {outcome.name}"
                + ("" if outcome.passed else f": {outcome.message}")
            )
    if not all(outcome.passed for outcome in outcomes):
        sys.exit(1)


@main.command()
@click.argument("problem")
@click.option(
    "--access",
    type=ACCESS_CHOICE,
    default=None,
    help="Offer this model and the ones below it only (default: every derivable model).",
)
@_session_options
@click.option(
    "--max-instances",
    type=click.IntRange(min=1),
    default=SessionConfig.max_instances,
    show_default=True,
    help="Most parallel instances a session may ask for at hello.",
)
@click.option(
    "--result",
    "result_path",
    type=click.Path(writable=True),
    default=None,
    help="Write the result record (JSON) to this file; with --listen, one file per session in this folder.",
)
@click.option(
    "--listen",
    default=None,
    metavar="ADDR",
    help="Serve many sessions over ZeroMQ at ipc:///PATH or tcp://HOST:PORT instead of stdin/stdout.",
)
@click.option("--allow-remote", is_flag=True, help="Allow --listen on a tcp host other than loopback.")
@click.option(
    "--idle-timeout",
    type=click.FloatRange(min=0, min_open=True),
    default=300.0,
    show_default=True,
    help="With --listen: drop a session that sent nothing for this many seconds.",
)
@click.option(
    "--max-sessions",
    type=click.IntRange(min=1),
    default=1000,
    show_default=True,
    help="With --listen: the most sessions held at once.",
)
@click.option(
    "--curve-secret",
    type=click.Path(exists=True, dir_okay=False),
    default=None,
    help="With --listen: the server's CURVE certificate (NAME.key_secret from `rlbench keygen`). Required on tcp.",
)
@click.option(
    "--authorized-keys",
    type=click.Path(exists=True, file_okay=False),
    default=None,
    help="With --listen: the folder of client certificates (NAME.key) allowed in. Required on tcp.",
)
@click.option(
    "--eval-secret-fd",
    type=click.IntRange(min=0),
    default=None,
    metavar="FD",
    help="Read the evaluation secret (hex) from this inherited descriptor, to its end: a secret in no "
    "argv, environment or file. `rlbench run` uses it.",
)
@click.option(
    "--result-fd",
    type=click.IntRange(min=0),
    default=None,
    metavar="FD",
    help="Write the result record (JSON) to this inherited descriptor and close it (a pipe to a runner).",
)
@click.option("--die-with-parent", is_flag=True, help="Exit when the process (thread) that started this one does.")
def serve(
    problem,
    access,
    kwargs,
    config,
    max_instances,
    result_path,
    listen,
    allow_remote,
    idle_timeout,
    max_sessions,
    curve_secret,
    authorized_keys,
    eval_secret_fd,
    result_fd,
    die_with_parent,
):
    """Serve PROBLEM to one client on stdin/stdout, or to many with --listen."""
    make_non_dumpable()  # the secret is in this process's memory: no other process of our uid may read it
    if die_with_parent:
        sandbox.die_with_parent()
    logging.basicConfig(level=logging.WARNING, format="rlbench serve: %(message)s")
    if eval_secret_fd is not None:
        with os.fdopen(eval_secret_fd) as stream:
            config.eval_secret = _secret(stream.read().strip())
    instance = _make(problem, kwargs)
    _require_access(instance, access)
    config.max_instances = max_instances
    config.access = None if access is None else derivable_from(access)
    try:
        hosted = Hosted(instance)
        check_reply_limits(hosted, config)
    except ValueError as error:  # invalid tables or factors (`rlbench check` says more), or too small a max_reply
        raise click.ClickException(f"{instance.name()} cannot be served: {error}") from None
    if listen is not None:
        if result_fd is not None:
            raise click.BadParameter(
                "--listen writes one record per session: use --result FOLDER", param_hint="--result-fd"
            )
        curve = _curve_keys(listen, curve_secret, authorized_keys)
        _serve_zmq(hosted, config, listen, allow_remote, idle_timeout, max_sessions, result_path, curve)
        return
    if curve_secret or authorized_keys:
        raise click.BadParameter("CURVE keys apply to --listen only", param_hint="--curve-secret")
    sinks = []
    if result_path is not None:
        sinks.append(functools.partial(write_record, path=result_path))
    if result_fd is not None:
        sinks.append(functools.partial(send_record, fd=result_fd))

    def deliver(record: dict) -> None:
        for sink in sinks:
            sink(record)

    # The protocol owns the real stdout; anything a problem prints goes to stderr instead.
    protocol_out = os.dup(1)
    os.dup2(2, 1)
    serve_stream(hosted, config, StreamTransport(0, protocol_out, config.max_frame), deliver)


def _curve_keys(address: str, server_secret: str | None, authorized_keys: str | None):
    """The CURVE keys of a --listen server: both or neither, and always both on tcp."""
    from rlbench_server.zmq_server import CurveKeys

    if bool(server_secret) != bool(authorized_keys):
        raise click.BadParameter("--curve-secret and --authorized-keys go together", param_hint="--curve-secret")
    if address.startswith("tcp://") and not server_secret:
        raise click.BadParameter(
            "a tcp server refuses unauthenticated clients: pass --curve-secret and "
            "--authorized-keys (`rlbench keygen` makes them)",
            param_hint="--listen",
        )
    return CurveKeys(server_secret, authorized_keys) if server_secret and authorized_keys else None


def _serve_zmq(hosted, config, address, allow_remote, idle_timeout, max_sessions, result_directory, curve) -> None:
    from rlbench_server.zmq_server import ZmqServer, check_address

    try:
        check_address(address, allow_remote)
        server = ZmqServer(
            hosted,
            config,
            address,
            idle_timeout=idle_timeout,
            max_sessions=max_sessions,
            result_directory=result_directory,
            curve=curve,
        )
    except (ValueError, OSError) as error:  # zmq.ZMQError is an OSError
        raise click.BadParameter(str(error), param_hint="--listen") from None
    if result_directory:
        os.makedirs(result_directory, exist_ok=True)

    def announce() -> None:
        click.echo(server.address)  # the bound endpoint (a tcp port of * is resolved here)
        sys.stdout.flush()

    server.serve_forever(ready=announce)


@main.command()
@click.argument("folder", type=click.Path(file_okay=False))
@click.argument("name")
def keygen(folder, name):
    """Make a CURVE key pair as FOLDER/NAME.key (public) and FOLDER/NAME.key_secret.

    A server takes its NAME.key_secret with --curve-secret; a client's NAME.key goes into the
    server's --authorized-keys folder. Clients take the keys as environment variables, which
    this command prints.
    """
    from rlbench_server.zmq_server import create_key_pair

    pair = create_key_pair(folder, name)
    click.echo(f"wrote {pair.public_file} (public) and {pair.secret_file} (secret, mode 0600)")
    click.echo(f"as a server: --curve-secret {pair.secret_file}; its clients set {SERVER_KEY_VARIABLE}='{pair.public}'")
    click.echo(
        f"as a client: {CLIENT_KEY_VARIABLE}='{pair.secret}', and {pair.public_file} goes into the "
        f"server's --authorized-keys folder"
    )


def _secret(text: str) -> bytes:
    try:
        return bytes.fromhex(text)
    except ValueError:
        raise click.BadParameter("the evaluation secret must be hex", param_hint="--eval-secret") from None


class Stopped(BaseException):
    """SIGINT or SIGTERM arrived: unwind, so that every `finally` ends what it started."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


@contextlib.contextmanager
def stoppable():
    """Turn SIGINT and SIGTERM into `Stopped` for the block; exit 128 + the signal's number after it.
    For any command that starts processes (`run`, installed ones)."""

    def stop(signum, frame):
        raise Stopped(signum)

    previous = {signum: signal.signal(signum, stop) for signum in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    except Stopped as stopped:
        click.echo(f"stopped by {stopped}: every process started here has ended", err=True)
        sys.exit(128 + stopped.signum)
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def _sandbox_options(function):
    """The limits of a sandboxed agent, for `run`."""
    defaults = Limits()
    options = [
        click.option(
            "--time-limit",
            type=click.FloatRange(min=0),
            default=None,
            help="Kill the agent after this many seconds (its CPU time is capped just above).",
        ),
        click.option(
            "--memory-mb",
            type=click.IntRange(min=16),
            default=defaults.memory_mb,
            show_default=True,
            help="Memory of all the agent's processes together, and each one's address space.",
        ),
        click.option(
            "--max-processes",
            type=click.IntRange(min=1),
            default=defaults.max_processes,
            show_default=True,
            help="Processes and threads the agent may hold at once.",
        ),
        click.option(
            "--readable",
            multiple=True,
            type=click.Path(exists=True, file_okay=False),
            help="A folder the sandboxed agent may read, besides the system, Python and the current one.",
        ),
        click.option(
            "--no-sandbox",
            is_flag=True,
            help="Run the agent unconfined, as you (the record says sandbox: false): it can then read the "
            "server's memory and signal it; only --time-limit and --memory-mb still bind it.",
        ),
    ]
    for option in reversed(options):
        function = option(function)
    return function


@main.command(context_settings={"allow_interspersed_args": False})
@click.option("--problem", required=True, help="Versioned problem id (mountain-car-v1) or source (file:PATH).")
@click.option("--access", type=ACCESS_CHOICE, required=True, help="The session's access model.")
@_session_options
@_sandbox_options
@click.option("--json", "as_json", is_flag=True, help="Print the server's result record as JSON.")
@click.argument("agent_command", nargs=-1, required=True)
def run(
    problem, access, kwargs, config, time_limit, memory_mb, max_processes, readable, no_sandbox, as_json, agent_command
):
    """Run AGENT_COMMAND, sandboxed, against PROBLEM over pipes and print the server's score.

    Example: rlbench run --problem mountain-car-v1 --access reset -- python -m rlbench_agent_random
    """
    make_non_dumpable()  # this process knows the secret too
    _require_access(_make(problem, kwargs), access)
    limits = Limits(memory_mb=memory_mb, max_processes=max_processes, time_limit_s=time_limit)
    try:
        with stoppable():
            outcome = runner.run(
                problem,
                access,
                list(agent_command),
                config,
                kwargs=kwargs,
                limits=limits,
                sandbox=not no_sandbox,
                readable=[Path(p) for p in readable],
            )
    except sandbox.SandboxUnavailable as error:
        raise click.ClickException(f"cannot sandbox the agent: {error} (or pass --no-sandbox)") from None
    except OSError as error:
        raise click.ClickException(f"cannot start the agent {agent_command[0]!r}: {error.strerror}") from None
    record = outcome.record
    if record is None:
        reason = (
            "timed out"
            if outcome.timed_out
            else f"went over {memory_mb} MB"
            if outcome.memory_exceeded
            else f"exited with code {outcome.agent_exit_code}"
        )
        failure = {
            "status": "no_result",
            "problem": problem,
            "access": access,
            "detail": f"the agent {reason} before the server finished evaluating it",
        }
        click.echo(json.dumps(failure, indent=2) if as_json else f"no score: {failure['detail']}")
        sys.exit(1)
    if as_json:
        click.echo(json.dumps(record, indent=2))
        return
    ci = record["ci95"]
    interval = f"[{ci[0]:.6g}, {ci[1]:.6g}]" if ci else "n/a"
    click.echo(
        f"{record['problem']} ({record['access']}): score {record['score']:.6g}  95% CI {interval}  "
        f"over {record['episodes']} {'blocks' if record['criterion'] == 'average_reward' else 'episodes'}; "
        f"{record['samples_used']} of {record['budget']} samples used; {record['wall_time_s']:.2f} s"
    )
