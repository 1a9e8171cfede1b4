#!/usr/bin/env bash
# Builds the one-message tf2_msgs package (scripts/tf2_msgs) into the venv, so the node can
# publish /tf_static; tf2_msgs has no PyPI wheel. A no-op when tf2_msgs already imports.
# Exit 0: importable (built now or before); else the last stderr line says why not. POSEPROBE_VENV: another venv.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$(cd "${POSEPROBE_VENV:-$root/.venv}" && pwd -P)"
py="$venv/bin/python"
check='from tf2_msgs.msg import TFMessage
from rclpy.type_support import check_for_type_support
check_for_type_support(TFMessage)'

fail() { echo "$1" >&2; exit 1; }

"$py" -c "$check" >/dev/null 2>&1 && exit 0
command -v cmake >/dev/null || fail "no cmake on PATH"
command -v "${CC:-cc}" >/dev/null || fail "no C compiler (cc) on PATH"
command -v "${CXX:-c++}" >/dev/null || fail "no C++ compiler (c++) on PATH"
py_inc="$("$py" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')"
[ -f "$py_inc/Python.h" ] || fail "no Python headers in $py_inc (python3-dev)"
np_inc="$("$py" -c 'import numpy; print(numpy.get_include())')" || fail "numpy does not import"

start=$(date +%s)
"$py" -m pip install -q -r "$root/requirements-tf2.txt" -c "$root/constraints.txt" \
  >/dev/null 2>&1 || fail "pip could not install requirements-tf2.txt"
build="$(mktemp -d)"
trap 'rm -rf "$build"' EXIT
log="$build/build.log"
generator=()
command -v ninja >/dev/null && generator=(-G Ninja)
# AMENT_PREFIX_PATH: the rosidl generators find the wheels' packages through the ament index.
if ! AMENT_PREFIX_PATH="$venv" cmake -S "$root/scripts/tf2_msgs" -B "$build" "${generator[@]}" \
    -DCMAKE_BUILD_TYPE=Release -DCMAKE_INSTALL_PREFIX="$venv" -DCMAKE_PREFIX_PATH="$venv" \
    -DPython3_EXECUTABLE="$py" -DPython3_FIND_VIRTUALENV=ONLY \
    -DPOSEPROBE_PY_INCLUDES="$py_inc;$np_inc" -DBUILD_TESTING=OFF >"$log" 2>&1; then
  tail -n 20 "$log" >&2; fail "cmake configure of tf2_msgs failed"
fi
if ! AMENT_PREFIX_PATH="$venv" cmake --build "$build" --parallel 2 >>"$log" 2>&1 \
    || ! cmake --install "$build" >>"$log" 2>&1; then
  tail -n 20 "$log" >&2; fail "build of tf2_msgs failed"
fi
"$py" -c "$check" >/dev/null 2>&1 || fail "tf2_msgs built but does not import"
echo "[setup] tf2_msgs built into $venv in $(( $(date +%s) - start )) s (/tf_static on)"
