#!/usr/bin/env bash
# Prints the path of a working Python 3.12 interpreter, or explains how to get one and exits 1.
# Order: $PYTHON, python3.12 on PATH (a pyenv shim only counts if it really runs), pyenv installs, /usr/bin.
set -u
try() { [ -n "$1" ] && "$1" -c 'import sys; assert sys.version_info[:2] == (3, 12)' >/dev/null 2>&1 && { command -v "$1" || echo "$1"; } && exit 0; }
try "${PYTHON:-}"
try "$(command -v python3.12 2>/dev/null)"
for p in "${PYENV_ROOT:-$HOME/.pyenv}"/versions/3.12*/bin/python3.12 /usr/local/bin/python3.12 /usr/bin/python3.12; do
  [ -x "$p" ] && try "$p"
done
echo "error: vla4d needs Python 3.12 (lerobot 0.6.1 requires >=3.12; robosuite 1.4.0 is not tested on 3.13)." >&2
echo "       Install it (e.g. 'pyenv install 3.12' or 'apt-get install python3.12 python3.12-venv')," >&2
echo "       or point PYTHON=/path/to/python3.12 at one." >&2
exit 1
