# The rosdep keys of package.xml and where each was checked (read by test/test_package_manifest.py).
#
# system: keys of rosdistro's rosdep database (github.com/ros/rosdistro), with what the key
#   installs on Debian, as read in rosdep/python.yaml at 000730dc5f916eb05b15d3f183bd1c17bf1b4722
#   and rosdep/base.yaml at 8f8e55cd3a6f055e591c8911156d447c3fcc5595.
# ros: ROS packages; rosdep resolves them from the distribution (noetic), not from rosdep/*.yaml;
#   the test asserts that each one is a package on ROS_PACKAGE_PATH.
system:
  darknet: {file: rosdep/base.yaml, debian: [darknet]}
  python3-matplotlib: {file: rosdep/python.yaml, debian: [python3-matplotlib]}
  python3-numpy: {file: rosdep/python.yaml, debian: [python3-numpy]}
  python3-onnxruntime-pip: {file: rosdep/python.yaml, debian: {pip: [onnxruntime]}}
  python3-opencv: {file: rosdep/python.yaml, debian: [python3-opencv]}
  python3-pymongo: {file: rosdep/python.yaml, debian: [python3-pymongo]}
  python3-pytest: {file: rosdep/python.yaml, debian: [python3-pytest]}
  python3-pytest-timeout: {file: rosdep/python.yaml, debian: [python3-pytest-timeout]}
  python3-rospkg: {file: rosdep/python.yaml, debian: [python3-rospkg]}
  python3-scipy: {file: rosdep/python.yaml, debian: [python3-scipy]}
  python3-skimage: {file: rosdep/python.yaml, debian: [python3-skimage]}
  python3-yaml: {file: rosdep/python.yaml, debian: [python3-yaml]}
ros:
  - catkin
  - genpy
  - geometry_msgs
  - message_generation
  - message_runtime
  - rosbag
  - rosgraph
  - rosgraph_msgs
  - roslaunch
  - rosmsg
  - rospy
  - rosservice
  - rostest
  - rviz
  - sensor_msgs
  - std_msgs
  - tf2_msgs
  - tf2_ros
  - visualization_msgs
# Checked and deliberately not declared:
#   python3-onnx: no such key (onnx is on package.xml's pip list).
#   python3-catkin-lint: a key, but for Debian it names python3-catkin-lint, which Debian 12
#     does not have (there it is catkin-lint, installed by tools/apt-packages.txt for the tests).
#   tf2_geometry_msgs: declared before, imported nowhere.
