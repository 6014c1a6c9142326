"""Every client library answers the conformance scenarios exactly as the Python reference does
(tests/conformance/README.md), over pipes, ipc and CURVE tcp."""

from pathlib import Path

import pytest
import runner

ROOT = Path(__file__).resolve().parents[1]
TESTEES = {
    "python": runner.REFERENCE,
    "c": [str(ROOT / "clients/c/build/rlb-conformance")],
    "rust": [str(ROOT / "clients/rust/target/release/rlbench-conformance")],
}


@pytest.mark.parametrize("transport", runner.TRANSPORTS)
@pytest.mark.parametrize("client", TESTEES)
def test_the_client_conforms(client, transport):
    testee = TESTEES[client]
    assert Path(testee[0]).exists(), f"{testee[0]} is not built: `make test` builds every client first"
    mismatches = runner.check(testee, transport)
    assert not mismatches, "\n".join(map(str, mismatches))


def test_a_testee_that_answers_wrongly_is_caught():
    mismatches = runner.check(["cat"], "pipe", ["reset-enforcement"])  # echoes its commands back
    scenario = next(s for s in runner.SCENARIOS if s["name"] == "reset-enforcement")
    assert len(mismatches) == len(scenario["commands"])
