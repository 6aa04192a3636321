#!/usr/bin/env bash
# Install into .venv, build every FMU and run the main job: 60 gait cycles of the hybrid
# FES + PAM orthosis co-simulated with fmpy, with plots and a summary in out/hybrid.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup-env.sh"
.venv/bin/dropfoot build --out build/fmus
.venv/bin/dropfoot simulate --controller hybrid --cycles 60 --out out/hybrid "$@"
