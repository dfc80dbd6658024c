"""ROS 2 I/O without ROS: CDR messages, Zenoh bridge key mappings, and the TF buffer."""
