# cartographer_ros_msgs/msg/LandmarkList (Humble 2.0.9002 / Jazzy 2.0.9003 releases).
# The array is `landmarks` since cartographer_ros PR #931 (2018); older ROS 2 ports
# used `landmark`, which changes the type hash.
std_msgs/Header header
cartographer_ros_msgs/LandmarkEntry[] landmarks
