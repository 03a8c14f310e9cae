#!/usr/bin/env bash
# Create .venv and install rq with a reproducible, CPU-only stack.
#   bash scripts/setup.sh            # uses python3.11 (or python3) and constraints.txt
# Why the steps are ordered like this:
#  1. torch first, pinned by constraints.txt: on a machine without a GPU the CPU wheel must be
#     in place before anything else asks for "torch", or pip would fetch a multi-GB CUDA build.
#     (Elsewhere, install the CPU torch wheel of your choice into .venv before running this.)
#  2. rq and its dependencies, pinned by constraints.txt (a tested lock of the whole stack).
#  3. imitation 1.0.1 with --no-deps: it pins stable-baselines3 2.2 / gymnasium 0.29, yet works
#     on the modern stack; the packages it imports at run time (tensorboard, tqdm, datasets,
#     jsonpickle -- the last one undeclared by imitation) are dependencies of rq itself.
#     `pip check` therefore reports imitation's pins: that is expected, don't run it in CI.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
PY=${PYTHON:-$(command -v python3.11 || command -v python3)}
start=$(date +%s)
if [ ! -x "$VENV/bin/python" ]; then
  "$PY" -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install -q --upgrade pip
"$VENV/bin/python" -m pip install -q -c constraints.txt torch
"$VENV/bin/python" -m pip install -q -c constraints.txt -e ".[dev,stats,ray]"
"$VENV/bin/python" -m pip install -q --no-deps -c constraints.txt imitation==1.0.1
touch "$VENV/.installed"
echo "rq installed in $VENV in $(( $(date +%s) - start )) s"
