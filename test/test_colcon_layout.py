"""colcon builds the package so that `ros2 run poseprobe_ros <exe>` finds lib/poseprobe_ros/<exe> (setup.cfg install_scripts)."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
VENV_BIN = REPO / ".venv" / "bin"
EXECUTABLES = ("probe_node", "replay_bag")


def _ros2_run_lookup(prefix_path: str, package: str, executable: str) -> Path:
    """What `ros2 run` does: ament_index package prefix + lib/<package>/<executable>, which must be executable."""
    code = (
        "import os, sys\n"
        "from ament_index_python.packages import get_package_prefix\n"
        f"prefix = get_package_prefix({package!r})\n"
        f"path = os.path.join(prefix, 'lib', {package!r}, {executable!r})\n"
        "assert os.path.isfile(path) and os.access(path, os.X_OK), path\n"
        "print(path)\n"
    )
    env = dict(os.environ, AMENT_PREFIX_PATH=prefix_path)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return Path(out.stdout.strip())


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory) -> Path:
    colcon = VENV_BIN / "colcon"
    if not colcon.exists():
        pytest.skip("colcon is not installed in .venv")
    base = tmp_path_factory.mktemp("colcon")
    cmd = [
        str(colcon), "--log-base", str(base / "log"), "build", "--base-paths", str(REPO),
        "--build-base", str(base / "build"), "--install-base", str(base / "install"),
    ]
    env = dict(os.environ, PATH=f"{VENV_BIN}:{os.environ.get('PATH', '')}")
    out = subprocess.run(cmd, cwd=base, env=env, capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    return base / "install"


@pytest.mark.parametrize("exe", EXECUTABLES)
def test_ros2_run_resolves_executables(colcon_install, exe):
    prefix = colcon_install / "poseprobe_ros"
    path = _ros2_run_lookup(str(prefix), "poseprobe_ros", exe)
    assert path == prefix / "lib" / "poseprobe_ros" / exe
    shebang = path.read_text().splitlines()[0]
    assert shebang.startswith("#!") and "python" in shebang


def test_installed_share_has_manifest_marker_and_params(colcon_install):
    share = colcon_install / "poseprobe_ros" / "share"
    assert (share / "ament_index" / "resource_index" / "packages" / "poseprobe_ros").is_file()
    assert (share / "poseprobe_ros" / "package.xml").is_file()
    assert (share / "poseprobe_ros" / "config" / "probe_node.yaml").is_file()


def test_installed_replay_bag_runs_from_install_tree(colcon_install, tmp_path):
    prefix = colcon_install / "poseprobe_ros"
    site = next((prefix / "lib").glob("python3*/site-packages"))
    env = dict(os.environ, AMENT_PREFIX_PATH=str(prefix), PYTHONPATH=str(site))
    exe = prefix / "lib" / "poseprobe_ros" / "replay_bag"
    out = subprocess.run([str(exe), "--help"], env=env, capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "--out" in out.stdout
    bad = subprocess.run(
        [str(exe), str(tmp_path / "missing.mcap"), "--out", str(tmp_path / "o"), "--no-progress"],
        env=env, capture_output=True, text=True, timeout=60, cwd=tmp_path,
    )
    assert bad.returncode != 0 and len(bad.stderr.strip().splitlines()) == 1, bad.stderr
    assert "missing.mcap" in bad.stderr
