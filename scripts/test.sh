#!/usr/bin/env bash
# Install everything the tests need into .venv, then lint, type-check and run the whole test
# suite in parallel (what CI runs). Extra arguments go to pytest.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup-env.sh"
.venv/bin/ruff check dropfoot cosim fmus
.venv/bin/mypy
.venv/bin/lint-imports
# --dist loadgroup: the hardware-in-the-loop tests (xdist_group "hil") run one after another
# on one worker, in real time; the rest spread over the others as usual.
exec .venv/bin/python -m pytest -n "${PYTEST_WORKERS:-auto}" --dist loadgroup "$@"
