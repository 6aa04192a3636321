#!/usr/bin/env bash
# Install into .venv, build every FMU and run the main job.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup-env.sh"
.venv/bin/dropfoot build --out build/fmus
.venv/bin/dropfoot size-pam
