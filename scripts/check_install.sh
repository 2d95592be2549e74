#!/usr/bin/env bash
# `pip install .` into a venv that already has its own torch 2.x must keep that torch (issue #19).
#
#   bash scripts/check_install.sh [TORCH_SPEC]      (default torch==2.13.0: the CPU build on local disk)
#
# Makes a fresh venv, installs TORCH_SPEC, records torch's version and file, installs this checkout,
# and fails unless torch is the same afterwards and `cospeech models verify` passes from the install.
set -euo pipefail
SPEC=${1:-torch==2.13.0}
HERE=$(cd "$(dirname "$0")/.." && pwd)
V=$(mktemp -d)/venv
python3 -m venv "$V"
"$V/bin/pip" install -q "$SPEC"
before=$("$V/bin/python" -c "import torch; print(torch.__version__, torch.__file__)" 2>/dev/null)
"$V/bin/pip" install -q "$HERE"
after=$("$V/bin/python" -c "import torch; print(torch.__version__, torch.__file__)" 2>/dev/null)
echo "torch before: $before"
echo "torch after:  $after"
[ "$before" = "$after" ] || { echo "pip install . replaced torch" >&2; exit 1; }
(cd "$(dirname "$V")" && "$V/bin/cospeech" models verify)
echo "ok: torch kept, shipped models verified from the installed package"
