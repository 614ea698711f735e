#!/usr/bin/env bash
# Create the virtual environment and install shadowqr with its test extras, at the exact
# versions of requirements.lock (refresh it with `make lock`).
# libzbar0 (for the zbar decoder) comes from Debian; it is installed when we are root,
# otherwise the zbar adapter reports itself unavailable and everything else works.
set -euo pipefail
PY=${1:-python3}
VENV=${2:-.venv}
LOCK=requirements.lock
if ! ldconfig -p 2>/dev/null | grep -q libzbar.so.0; then
    if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
        (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends libzbar0) \
            || echo "setup: could not install libzbar0; the zbar decoder will be unavailable" >&2
    else
        echo "setup: libzbar0 missing and not root; the zbar decoder will be unavailable" >&2
    fi
fi
[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
# pip first, at the locked version, then everything else from the lock
"$VENV/bin/python" -m pip install -q "$(grep -E '^pip==' "$LOCK" | cut -d' ' -f1)"
"$VENV/bin/python" -m pip install -q -r "$LOCK"
# the project itself: its dependencies are all in the lock, built with the locked setuptools
"$VENV/bin/python" -m pip install -q --no-deps --no-build-isolation -e .
"$VENV/bin/python" -m pip check
