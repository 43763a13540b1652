#!/usr/bin/env bash
# The first install as `make` does it (a fresh venv, pip install -c constraints.txt -e ".[test]"), with pip's
# cache off so every package is fetched: prints its wall time and the venv's size on disk. The README's
# figures come from this script; the venv is made in a temporary folder and removed.
#   bash .ci/measure_install.sh            (PYTHON=python3.12 bash .ci/measure_install.sh for another Python)
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
start=$(date +%s)
"$PYTHON" -m venv "$work/venv"
"$work/venv/bin/python" -m pip install -q --no-cache-dir --upgrade pip
"$work/venv/bin/python" -m pip install -q --no-cache-dir -c constraints.txt -e ".[test]"
end=$(date +%s)
size=$(du -sm "$work/venv" | cut -f1)
echo "first install: $((end - start)) s wall, venv ${size} MB ($("$PYTHON" --version), $(nproc) cores)"
