#!/usr/bin/env bash
# Install the Reachy 2021 backend (reachy-sdk 0.7.0) next to placo and rerun-sdk (numpy 2).
#
# reachy-sdk depends on mobile-base-sdk, whose metadata pins numpy <= 1.26.4, while placo
# (through cmeel-boost) needs numpy >= 2.3 and rerun-sdk numpy >= 2.  reachy_sdk itself runs on
# numpy 2; mobile_base_sdk is only used with ReachySDK(with_mobile_base=True).  So:
#   1. the SDK's real runtime needs (the `reachy` extra of cernet),
#   2. reachy-sdk and reachy-sdk-api with --no-deps (no mobile-base-sdk, no opencv-python GUI
#      build, no grpcio-tools: the generated stubs are in reachy-sdk-api already),
#   3. cernet puts a stand-in for mobile_base_sdk on sys.modules when it is absent
#      (cernet_backends/reachy/mobile_base_standin.py); nothing to do here.
# Safe to run again.  Usage: scripts/install_reachy.sh [python]   (default: python on PATH)
set -euo pipefail

PY="${1:-python}"
# the SDK's runtime needs = the `reachy` extra of cernet (pip install 'cernet[reachy]')
"$PY" -m pip install -q "grpcio>=1.37" "protobuf>=3.20" "pyquaternion" "opencv-python-headless"
"$PY" -m pip install -q --no-deps "reachy-sdk-api==0.7.3" "reachy-sdk==0.7.0"

# numpy must still be 2.x, and the SDK must import (through cernet, which adds the stand-in)
"$PY" - <<'EOF'
import numpy
assert int(numpy.__version__.split(".")[0]) >= 2, f"numpy {numpy.__version__}: something downgraded it"
from cernet_backends.reachy.sdk import import_reachy_sdk
sdk = import_reachy_sdk()
print(f"reachy-sdk OK ({sdk.__file__}); numpy {numpy.__version__}")
EOF
