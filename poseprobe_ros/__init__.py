"""poseprobe_ros: camera poses, probe shape and a scene model from a few unposed views.

The method is "Generic Objects as Pose Probes for Few-shot View Synthesis".
`poseprobe_ros.core` holds the method and imports no ROS package; the node,
the bag replay and the ROS message conversions sit around it.
"""
import os

# numpy/scipy's OpenBLAS threads busy-wait between calls: on a 2-core box they fight torch's threads and each
# other for the small matrices here (BENCHMARKS.md, "BLAS threads"). Set before numpy loads; a user's setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__version__ = "0.1.0"
