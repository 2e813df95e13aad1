#!/usr/bin/env bash
# Create ./.venv with a Python >= 3.12 and install restirjax into it (editable).
#   bash tools/venv.sh            -> the package and its runtime dependencies
#   bash tools/venv.sh test       -> plus the test extras (pytest, xdist, hypothesis, launchers, notebooks)
# Finds the interpreter as $PYTHON, python3.13, python3.12, python3, or a pyenv-installed 3.12+.
set -euo pipefail
cd "$(dirname "$0")/.."
extras="${1:-}"
ok() { "$1" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 12) else 1)' >/dev/null 2>&1; }
py=""
for c in "${PYTHON:-}" python3.13 python3.12 python3; do
  [ -n "$c" ] && command -v "$c" >/dev/null 2>&1 && ok "$c" && { py="$c"; break; }
done
if [ -z "$py" ]; then
  for c in "$HOME"/.pyenv/versions/3.1[2-9]*/bin/python3 /usr/local/bin/python3.1[2-9] /usr/bin/python3.1[2-9]; do
    [ -x "$c" ] && ok "$c" && { py="$c"; break; }
  done
fi
[ -n "$py" ] || { echo "tools/venv.sh: no Python >= 3.12 found (set PYTHON=/path/to/python3.12)" >&2; exit 1; }
if [ ! -x .venv/bin/python ] || ! ok .venv/bin/python; then
  rm -rf .venv
  "$py" -m venv .venv
fi
.venv/bin/python -m pip install -q --disable-pip-version-check -U pip
spec="."
[ "$extras" = "test" ] && spec=".[test]"
.venv/bin/python -m pip install -q --disable-pip-version-check -e "$spec"
