"""Simulator: virtual corridor, robot, odometry, UWB radio, virtual Cartographer."""
