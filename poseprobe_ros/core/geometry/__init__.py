"""Pose and camera maths (numpy/torch), the one place where conventions are fixed."""
