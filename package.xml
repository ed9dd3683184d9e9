<?xml version="1.0"?>
<package format="3">
  <name>yolo_store</name>
  <version>0.1.0</version>
  <description>
    Persistent object map for a household robot: YOLO detections on an organized
    RGB-D point cloud are lifted to 3D boxes in the map frame, stored in MongoDB
    (mongodb_store document format) and fused into one object per real object,
    shown in RViz and queryable after restarts.
  </description>
  <maintainer email="maintainers@yolo-store.invalid">yolo_store maintainers</maintainer>
  <license>BSD</license>

  <buildtool_depend>catkin</buildtool_depend>

  <build_depend>message_generation</build_depend>
  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>sensor_msgs</depend>
  <depend>visualization_msgs</depend>
  <exec_depend>message_runtime</exec_depend>
  <exec_depend>rospy</exec_depend>
  <exec_depend>tf2_ros</exec_depend>
  <exec_depend>tf2_geometry_msgs</exec_depend>
  <exec_depend>rosbag</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-pymongo</exec_depend>
  <exec_depend>rviz</exec_depend>

  <test_depend>rostest</test_depend>
  <test_depend>python3-pytest</test_depend>
</package>
