"""Trackers: the ground-truth oracle and the GTSAM visual(-inertial) odometry."""
