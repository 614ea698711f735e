#!/usr/bin/env bash
# Create the virtual environment and install shadowqr with its test extras, at the exact
# versions of requirements.lock (refresh it with `make lock`).
# From Debian, when we are root: libzbar0 (for the zbar decoder; without it the zbar
# adapter reports itself unavailable and everything else works) and libllvm19 (Mitsuba's
# vectorized llvm_ad_rgb variant, 2x faster path renders; without it sim.path uses
# scalar_rgb, as it does with Debian 12's default LLVM 15, which Dr.Jit cannot use).
set -euo pipefail
PY=${1:-python3}
VENV=${2:-.venv}
LOCK=requirements.lock
missing=()
ldconfig -p 2>/dev/null | grep -q libzbar.so.0 || missing+=(libzbar0)
ls /usr/lib/*/libLLVM-19.so* >/dev/null 2>&1 || missing+=(libllvm19)
if [ ${#missing[@]} -gt 0 ]; then
    if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
        apt-get update -qq || true
        for pkg in "${missing[@]}"; do
            DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "$pkg" \
                || echo "setup: could not install $pkg (zbar decoder unavailable / slower path renders)" >&2
        done
    else
        echo "setup: ${missing[*]} missing and not root (zbar decoder unavailable / slower path renders)" >&2
    fi
fi
[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
# pip first, at the locked version, then everything else from the lock
"$VENV/bin/python" -m pip install -q "$(grep -E '^pip==' "$LOCK" | cut -d' ' -f1)"
"$VENV/bin/python" -m pip install -q -r "$LOCK"
# the project itself: its dependencies are all in the lock, built with the locked setuptools
"$VENV/bin/python" -m pip install -q --no-deps --no-build-isolation -e .
"$VENV/bin/python" -m pip check
