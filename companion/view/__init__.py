"""``uwb-carto view``: a live or recorded picture of the robot, anchors and landmarks (Rerun)."""
