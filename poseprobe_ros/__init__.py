"""poseprobe_ros: camera poses, probe shape and a scene model from a few unposed views.

The method is "Generic Objects as Pose Probes for Few-shot View Synthesis".
`poseprobe_ros.core` holds the method and imports no ROS package; the node,
the bag replay and the ROS message conversions sit around it.
"""
__version__ = "0.1.0"
