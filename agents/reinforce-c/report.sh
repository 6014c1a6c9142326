#!/usr/bin/env bash
# The numbers behind this agent's published results: learning curves and server scores
# against the random agent, with fixed seeds and evaluation secret. Run from the repo root
# after `make test` (or `make -C agents/reinforce-c` and `make install`).
set -euo pipefail
cd "$(dirname "$0")/../.."
RUN=".venv/bin/rlbench run --access reset --seed 1 --eval-secret $(printf 'ab%.0s' {1..32})"
scratch=$(mktemp -d)
for problem in kakade-two-state-v1 mccallum-maze-v1; do
  echo "== $problem"
  # The sandboxed agent writes no file of ours: its curve comes through its output, to our stderr.
  # No checkpoints: they would be paid from the budget, and the random agent, scored next, takes none.
  $RUN --problem "$problem" -- agents/reinforce-c/build/reinforce --checkpoints 0 --curve - 2> "$scratch/$problem.log"
  grep -E '^(update,|[0-9]+,)' "$scratch/$problem.log" > "$scratch/$problem.csv"
  $RUN --problem "$problem" -- .venv/bin/python -m rlbench_agent_random 2>/dev/null
  echo "learning curve (ten rows of the CSV, evenly spaced):"
  rows=$(($(wc -l < "$scratch/$problem.csv") - 1))
  awk -F, -v every=$(( rows >= 10 ? rows / 10 : 1 )) 'NR == 1 || (NR - 1) % every == 0' "$scratch/$problem.csv" \
    | column -t -s,
done
rm -rf "$scratch"
