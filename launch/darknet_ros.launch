<launch>
  <!-- yolo_store on the boxes of a darknet_ros node (started separately, or
       detector.launch darknet_ros_names:=true): local database (optional), object mapping
       in topic mode on darknet_ros's BoundingBoxes, database node, fused object map (and
       RViz).  No yolo_store detector is started. -->
  <arg name="environment" default="default" doc="map environment (room); one database per environment"/>
  <arg name="mongodb_uri" default="mongodb://127.0.0.1:62345/?directConnection=true"
       doc="server; with authentication name only the user: mongodb://USER@host:port/?authSource=admin"/>
  <arg name="mongodb_password_env" default="YOLO_STORE_MONGODB_PASSWORD" doc="environment variable with the password"/>
  <arg name="mongodb_password_file" default="" doc="file with the password instead"/>
  <arg name="start_server" default="true" doc="start a local MongoDB-protocol server"/>
  <arg name="cloud_topic" default="/hsrb/head_rgbd_sensor/depth_registered/rectified_points"/>
  <arg name="camera_frame" default="head_rgbd_sensor_rgb_frame"/>
  <arg name="map_frame" default="map"/>
  <arg name="boxes_topic" default="/darknet_ros/bounding_boxes"
       doc="darknet_ros's BoundingBoxes (its publishers/bounding_boxes/topic)"/>
  <arg name="rviz" default="false"/>

  <include file="$(find yolo_store)/launch/database.launch">
    <arg name="environment" value="$(arg environment)"/>
    <arg name="mongodb_uri" value="$(arg mongodb_uri)"/>
    <arg name="mongodb_password_env" value="$(arg mongodb_password_env)"/>
    <arg name="mongodb_password_file" value="$(arg mongodb_password_file)"/>
    <arg name="start_server" value="$(arg start_server)"/>
  </include>

  <!-- Boxes matched to clouds by image_header.stamp: darknet_ros must detect on the colour
       image taken with the cloud (same stamp). -->
  <node pkg="yolo_store" type="object_mapping_node" name="object_mapping" output="screen" required="false">
    <rosparam command="load" file="$(find yolo_store)/config/object_mapping.yaml"/>
    <param name="cloud_topic" value="$(arg cloud_topic)"/>
    <param name="camera_frame" value="$(arg camera_frame)"/>
    <param name="map_frame" value="$(arg map_frame)"/>
    <param name="detection_mode" value="topic"/>
    <param name="boxes_topic" value="$(arg boxes_topic)"/>
  </node>

  <node pkg="yolo_store" type="object_map_node" name="object_map" output="screen">
    <rosparam command="load" file="$(find yolo_store)/config/object_map.yaml"/>
    <param name="mongodb_uri" value="$(arg mongodb_uri)"/>
    <param name="mongodb_password_env" value="$(arg mongodb_password_env)"/>
    <param name="mongodb_password_file" value="$(arg mongodb_password_file)"/>
    <param name="map_frame" value="$(arg map_frame)"/>
    <param name="cloud_topic" value="$(arg cloud_topic)"/>
    <param name="camera_frame" value="$(arg camera_frame)"/>
  </node>

  <node if="$(arg rviz)" pkg="rviz" type="rviz" name="rviz" args="-d $(find yolo_store)/rviz/yolo_store.rviz"/>
</launch>
