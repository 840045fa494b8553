#!/usr/bin/env bash
# One command on a fresh machine: install cernet with its test extras and run the tests.
set -euo pipefail
cd "$(dirname "$0")/.."
echo "test.sh: installs cernet and its test extras into ${VIRTUAL_ENV:-.venv}; where Debian's chromium is missing" \
     "it also runs apt-get install chromium (sudo -n when not root; CERNET_NO_APT=1 skips it)" >&2
bash scripts/install.sh test
[ -n "${VIRTUAL_ENV:-}" ] || source .venv/bin/activate
# the extras installed above: the tests of those backends fail, not skip, if one is missing
export CERNET_TEST_EXTRAS="${CERNET_TEST_EXTRAS:-dynamixel}"
# --fast: the fast lane (a few minutes): every test but those marked slow (tests/slow_tests.txt, the
# ones measured at 2 s or more) and the browser test; CI runs everything
if [ "${1:-}" = "--fast" ]; then
  shift
  set -- -m "not slow and not viewer" "$@"
fi
python -m pytest "$@"
