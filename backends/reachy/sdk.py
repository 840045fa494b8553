"""Importing reachy-sdk 0.7.0 safely (lazily: only the Reachy backend and its tests call this).

Two traps of reachy-sdk 0.7.0 (Pollen Robotics; seen here, see docs/reachy.md):
- ``reachy_sdk`` imports ``mobile_base_sdk`` at module level; when that package is absent (the
  documented install skips it for its numpy pin) a stand-in is put on ``sys.modules``;
- ``mobile_base_sdk`` must never be imported before ``reachy_sdk``: its Reachy 2 protos register
  another ``kinematics.proto`` and the arm kinematics stubs of ``reachy_sdk_api`` then fail to
  load.  So the Reachy 2021 stubs are imported first, then ``reachy_sdk``.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys

from cernet_cli.robot.backend import BackendError

# how reachy-sdk goes in: the one hint ReachyBackend.install (cernet backends, cernet doctor) and
# the messages below give; reachy-sdk itself goes in with --no-deps (mobile-base-sdk pins numpy<=1.26)
INSTALL_COMMAND = "bash scripts/install_reachy.sh (pip install 'cernet[reachy]' plus reachy-sdk==0.7.0 --no-deps)"
INSTALL = f"install it with: {INSTALL_COMMAND}"


def import_reachy_sdk():
    """Return the ``reachy_sdk`` module, or raise BackendError saying how to install it."""
    if "reachy_sdk" in sys.modules:
        return sys.modules["reachy_sdk"]
    for mod in ("reachy_sdk", "reachy_sdk_api", "grpc", "google.protobuf", "pyquaternion", "cv2"):
        try:
            found = importlib.util.find_spec(mod) is not None
        except ModuleNotFoundError:
            found = False
        if not found:
            raise BackendError(f"the Reachy backend needs the Python module {mod!r}, which is not installed; {INSTALL}")
    os.environ.setdefault("GRPC_VERBOSITY", "ERROR")  # no gRPC info logs (GOAWAY...) on a lost robot
    if "mobile_base_sdk" not in sys.modules and importlib.util.find_spec("mobile_base_sdk") is None:
        from . import mobile_base_standin

        sys.modules["mobile_base_sdk"] = mobile_base_standin
    try:
        # the Reachy 2021 kinematics protos first (see the module docstring)
        importlib.import_module("reachy_sdk_api.kinematics_pb2")
        importlib.import_module("reachy_sdk_api.arm_kinematics_pb2")
        return importlib.import_module("reachy_sdk")
    except Exception as e:  # protobuf version clashes, a half-installed SDK ...
        raise BackendError(f"reachy_sdk could not be imported ({type(e).__name__}: {e}); {INSTALL}") from e
