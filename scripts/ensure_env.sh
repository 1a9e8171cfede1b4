#!/usr/bin/env bash
# Creates .venv at the checkout's root if it is missing or its pins changed, and
# installs the project into it (editable). Safe to run again: it is a no-op then.
# Then the optional tf2_msgs build (/tf_static); its failure never fails the set-up.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
stamp=".venv/.poseprobe-env-stamp"
want="$(cat requirements.txt requirements-nodeps.txt constraints.txt setup.py | sha256sum | cut -d' ' -f1)"
optional_tf2_msgs() {
  # tf2_msgs has no wheel: build it when a compiler and cmake exist, else say /tf_static is off.
  local why rc=0
  { why="$(bash scripts/build_tf2_msgs.sh 2>&1 1>&3 3>&-)" || rc=$?; } 3>&1
  if [ "$rc" -ne 0 ]; then
    why="${why##*$'\n'}"
    echo "[setup] /tf_static off: ${why:-scripts/build_tf2_msgs.sh exited $rc} (the PoseStamped topics stay)"
  fi
  return 0
}
if [ -x .venv/bin/python ] && [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  optional_tf2_msgs
  exit 0
fi
start=$(date +%s)
echo "[setup] creating the environment in .venv (one time, a few minutes)"
PY="${PYTHON:-python3}"
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade "pip>=23" >/dev/null 2>&1 || true
# torch first, pinned: no other package may pull a different (multi-GB) build.
.venv/bin/python -m pip install -q -c constraints.txt $(grep -E '^(torch|torchvision)==' requirements.txt)
.venv/bin/python -m pip install -q -r requirements.txt -c constraints.txt
.venv/bin/python -m pip install -q --no-deps -r requirements-nodeps.txt
.venv/bin/python -m pip install -q --no-deps --no-build-isolation -e .
echo "$want" > "$stamp"
optional_tf2_msgs
echo "[setup] done in $(( $(date +%s) - start )) s, $(du -sh .venv | cut -f1) in .venv"
