"""The Python client's conformance testee (README.md in this folder): commands in, JSON lines out."""

from __future__ import annotations

import json
import math
import sys

import numpy as np

import rlbench


def plain(value):
    """numpy and Python values as the JSON the contract asks for."""
    if isinstance(value, np.ndarray):  # a point is flat; a batch is a list of flat points
        return [plain(item) for item in (value.reshape(len(value), -1) if value.ndim >= 2 else value)]
    if isinstance(value, (list, tuple)):
        return [plain(item) for item in value]
    if isinstance(value, dict):
        return {key: plain(item) for key, item in value.items()}
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else ("nan" if math.isnan(value) else ("inf" if value > 0 else "-inf"))
    return value


class Testee:
    def __init__(self):
        self.session: rlbench.Session | None = None

    def state(self, words: list[str]):
        space = self.session.state_space
        if isinstance(space, rlbench.Discrete):
            return int(words[0])
        return np.array([float(word) for word in words])

    def run(self, line: str):
        command, *words = line.split(" ")
        session = self.session
        if command == "connect":
            self.session = rlbench.connect(access=words[0], instances=int(words[1]))
            s = self.session
            return {
                "problem": s.problem,
                "access": s.access,
                "budget": s.budget,
                "instances": s.instances,
                "evaluation_episodes": s.evaluation_episodes,
            }
        if command == "ping":
            return session.ping()
        if command == "tables":
            t = session.tables()
            return {
                "num_states": t.num_states,
                "num_actions": t.num_actions,
                "num_observations": t.num_observations,
                "transition": t.transition,
                "observation": t.observation,
                "reward": t.reward.ravel(),
                "start": t.start,
                "terminal": t.terminal,
            }
        if command == "start":
            return session.start(seed=int(words[0]))[0]
        if command == "start_batch":
            first, count = int(words[0]), int(words[1])
            return session.start_batch(seeds=range(first, first + count))[0]
        if command == "start_count":
            return session.start_batch(count=int(words[0]))[0]
        if command in ("sample", "sample_unseeded"):
            seed = int(words.pop(0)) if command == "sample" else None
            transition = session.sample(self.state(words[1:]), int(words[0]), seed=seed)
            return {
                "state": transition.state,
                "observation": transition.observation,
                "reward": transition.reward,
                "terminal": transition.terminal,
            }
        if command == "sample_batch":
            first, count, action = int(words[0]), int(words[1]), int(words[2])
            state = self.state(words[3:])
            batch = session.sample_batch([state] * count, [action] * count, seeds=range(first, first + count))
            return {
                "states": batch.states,
                "observations": batch.observations,
                "rewards": batch.rewards,
                "terminal": batch.terminal,
            }
        if command == "reset":
            return session.reset_batch()[1]
        if command == "step":
            batch = session.step_batch([int(word) for word in words])
            return {
                "observations": batch.observations,
                "rewards": batch.rewards,
                "terminated": batch.terminated,
                "truncated": batch.truncated,
            }
        if command == "evaluate":
            action = int(words[0])
            record = session.evaluate(lambda observation: action)
            return {"score": record["score"], "episodes": record["episodes"], "samples_used": record["samples_used"]}
        if command == "checkpoint":
            action = int(words[0])
            record = session.evaluate(lambda observation: action, checkpoint=True)
            return {
                "checkpoint": record["checkpoint"],
                "score": record["score"],
                "episodes": record["episodes"],
                "samples_used": record["samples_used"],
            }
        if command == "close":
            return session.close()
        raise KeyError(command)


def main() -> None:
    testee = Testee()
    for line in sys.stdin:
        try:
            answer = {"ok": plain(testee.run(line.rstrip("\n")))}
        except KeyError:
            answer = {"error": "testee_unknown_command", "fatal": False}
        except rlbench.RlbenchError as error:
            code = error.code.value if error.code is not None else "connection_closed"
            answer = {"error": code, "fatal": error.fatal}
        print(json.dumps(answer), flush=True)
    if testee.session is not None:
        testee.session.close()


if __name__ == "__main__":
    main()
