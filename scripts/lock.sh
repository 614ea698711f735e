#!/usr/bin/env bash
# Refresh requirements.lock from pyproject.toml, then prove it: install it into a fresh
# virtual environment and run the test suite there. `make lock` runs this.
# The lock is for the project's machines (CPython 3.11, Linux x86_64); pyproject.toml keeps
# the ranges for other installs.
set -euo pipefail
PY=${1:-python3}
tools=$(mktemp -d)
trap 'rm -rf "$tools"' EXIT
"$PY" -m venv "$tools/uv"
"$tools/uv/bin/python" -m pip install -q uv
{
    echo "# The exact versions that 'make demo' and 'make test' install (scripts/setup.sh)."
    echo "# Made by 'make lock' (scripts/lock.sh) from pyproject.toml and scripts/lock-build.in;"
    echo "# do not edit by hand."
    "$tools/uv/bin/uv" pip compile pyproject.toml scripts/lock-build.in --extra test \
        --python-version 3.11 --python-platform x86_64-manylinux_2_28 \
        --no-header --annotation-style line --quiet
} > requirements.lock.tmp
mv requirements.lock.tmp requirements.lock
echo "lock: requirements.lock written; checking it on a fresh install in .venv-lock/"
rm -rf .venv-lock
bash scripts/setup.sh "$PY" .venv-lock >/dev/null
.venv-lock/bin/python -m pytest -q
rm -rf .venv-lock
echo "lock: the suite passed on a fresh install of requirements.lock"
