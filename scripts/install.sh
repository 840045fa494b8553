#!/usr/bin/env bash
# Install cernet into ./.venv (or into the virtual environment that is already active).
#   bash scripts/install.sh            # the tool
#   bash scripts/install.sh test       # the tool + everything the tests need
# torch==2.13.0 goes in first: it is the CPU wheel; a bare `torch` requirement on an empty
# environment would pull a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
what="${1:-}"
if [ -z "${VIRTUAL_ENV:-}" ]; then
  [ -x .venv/bin/python ] || python3 -m venv .venv
  # shellcheck disable=SC1091
  source .venv/bin/activate
fi
# pip's own progress is shown (minutes on a slow link), each step announced with the time
# (--progress-bar is an option of `pip install`, so it goes after the subcommand)
pip() { echo "install $(date +%T): pip $*" >&2; local cmd=$1; shift; python -m pip --disable-pip-version-check "$cmd" --progress-bar on "$@"; }
pip install torch==2.13.0
if [ "$what" = "test" ]; then
  pip install -e ".[test,dynamixel,mujoco]"   # the Ray tests of `cernet sweep` skip without ray (pip install ".[sweep]")
  # the browser of tests/test_viewer_real.py (Rerun's web viewer, driven by Playwright): the
  # distribution's Chromium, never `playwright install`; without it that test skips
  if ! command -v chromium >/dev/null 2>&1 && ! command -v chromium-browser >/dev/null 2>&1 \
     && command -v apt-get >/dev/null 2>&1 && [ -z "${CERNET_NO_APT:-}" ]; then
    echo "install $(date +%T): apt-get install chromium (Debian's, for tests/test_viewer_real.py; CERNET_NO_APT=1 skips it)" >&2
    # --no-install-recommends: the browser alone, not the desktop daemons Debian recommends with it
    # (avahi-daemon, cups-pk-helper, ...)
    apt=(apt-get install -y -q --no-install-recommends chromium)
    if [ "$(id -u)" = 0 ]; then "${apt[@]}" || (apt-get update -q && "${apt[@]}") || true
    elif command -v sudo >/dev/null 2>&1; then sudo -n "${apt[@]}" || true
    fi
  fi
  bash scripts/install_reachy.sh
  pip install -e plugins/cernet-plotter
else
  pip install -e .
fi
echo "cernet installed in ${VIRTUAL_ENV}: run 'source ${VIRTUAL_ENV}/bin/activate' to use it" >&2
