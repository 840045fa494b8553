#!/usr/bin/env bash
# One command on a fresh machine: install cernet and run the main job on the built-in defaults
# (built-in alphabet, simulator): train, generate, perturb, infer, report.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
source .venv/bin/activate 2>/dev/null || true
cernet demo "$@"
