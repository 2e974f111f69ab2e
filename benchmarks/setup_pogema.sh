#!/usr/bin/env bash
# POGEMA pins gymnasium 0.28 and numpy < 2, so it gets its own virtual environment.
set -euo pipefail
venv="${1:-/tmp/pogema-venv}"
python3 -m venv "$venv"
"$venv/bin/pip" install -q pogema==1.4.0
echo "$venv/bin/python"
