"""Recording the companion's traffic to rosbag2 MCAP, crash safety, and replay through the loop."""
