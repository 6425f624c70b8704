#!/bin/sh
# Create (or reuse) the project's virtual environment and install the package with its
# test, plot and fleet extras. Works on a fresh Debian-like machine with Python 3.11: if the
# interpreter lacks venv/ensurepip (Debian's python3 without python3-venv) and we are
# root with apt, installs python3-venv; otherwise says what to install.
set -eu
venv=${1:-.venv}
python=${PYTHON:-python3}

if ! command -v "$python" >/dev/null 2>&1; then
    echo "setup: $python not found; install Python 3.11 or newer (Debian: apt-get install python3)" >&2
    exit 2
fi
if ! "$python" -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then
    echo "setup: $python is $("$python" -V 2>&1); torquecomp needs Python 3.11 or newer" >&2
    exit 2
fi
if [ ! -x "$venv/bin/python" ]; then
    if ! "$python" -m venv "$venv" 2>/dev/null; then
        rm -rf "$venv"
        if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
            echo "setup: installing python3-venv (Debian)" >&2
            apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3-venv >/dev/null
            "$python" -m venv "$venv"
        else
            echo "setup: '$python -m venv' failed; install the venv module (Debian: apt-get install python3-venv)" >&2
            exit 2
        fi
    fi
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade pip
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check -e '.[test,plot,fleet]'
