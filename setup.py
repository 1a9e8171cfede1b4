"""ament_python package: `ros2 run poseprobe_ros probe_node` and `replay_bag`."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "poseprobe_ros"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=["poseprobe_ros", "poseprobe_ros.*", "msg_conventions", "msg_conventions.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="poseprobe_ros maintainers",
    maintainer_email="maintainers@poseprobe-ros.invalid",
    description="Pose probes for few-shot view synthesis as a ROS 2 node",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "probe_node = poseprobe_ros.node:main",
            "replay_bag = poseprobe_ros.replay:main",
            "make_synthetic_bags = poseprobe_ros.synth.cli:main",
            "make_arm_bags = poseprobe_ros.synth.arm_cli:main",
        ],
    },
)
