#!/usr/bin/env bash
# The README's main command: set up if needed, then estimate poses on a bundled bag.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/ensure_env.sh"
cd "$root"
bag="${1:-bags/synth_can_3view.mcap}"
out="${2:-results/demo}"
exec .venv/bin/replay_bag "$bag" --out "$out"
