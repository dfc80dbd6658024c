# cartographer_ros_msgs/msg/LandmarkEntry (Humble 2.0.9002 / Jazzy 2.0.9003 releases)
string id
geometry_msgs/Pose tracking_from_landmark_transform
float64 translation_weight
float64 rotation_weight
