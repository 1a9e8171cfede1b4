#!/usr/bin/env bash
# The README's test command: set up if needed, then run the whole test suite.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/ensure_env.sh"
cd "$root"
# DDS stays on loopback, in a domain of its own (the suite refuses to start rclpy otherwise).
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-77}"
export HF_HUB_OFFLINE=1
exec .venv/bin/python -m pytest test "$@"
