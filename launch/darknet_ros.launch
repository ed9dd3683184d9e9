<launch>
  <!-- yolo_store on the boxes of a darknet_ros node (started separately, or
       detector.launch darknet_ros_names:=true): yolo_store.launch without its detector, the
       mapping node in topic mode on darknet_ros's BoundingBoxes.  Boxes are matched to
       clouds by image_header.stamp: darknet_ros must detect on the colour image taken with
       the cloud (same stamp). -->
  <arg name="environment" default="default" doc="map environment (room); one database per environment"/>
  <arg name="mongodb_uri" default="" doc="server, as yolo_store.launch's"/>
  <arg name="mongodb_password_env" default="YOLO_STORE_MONGODB_PASSWORD" doc="environment variable with the password"/>
  <arg name="mongodb_password_file" default="" doc="file with the password instead"/>
  <arg name="database" default="message_store" doc="database of the arrays and the map"/>
  <arg name="start_server" default="true" doc="start a local MongoDB-protocol server"/>
  <arg name="use_sim_time" default="false" doc="true: every node on /clock, sets /use_sim_time"/>
  <arg name="cloud_topic" default="hsrb/head_rgbd_sensor/depth_registered/rectified_points"/>
  <arg name="camera_frame" default="head_rgbd_sensor_rgb_frame"/>
  <arg name="map_frame" default="map"/>
  <arg name="boxes_topic" default="darknet_ros/bounding_boxes"
       doc="darknet_ros's BoundingBoxes (its publishers/bounding_boxes/topic)"/>
  <arg name="rviz" default="false"/>

  <include file="$(find yolo_store)/launch/yolo_store.launch">
    <arg name="environment" value="$(arg environment)"/>
    <arg name="mongodb_uri" value="$(arg mongodb_uri)"/>
    <arg name="mongodb_password_env" value="$(arg mongodb_password_env)"/>
    <arg name="mongodb_password_file" value="$(arg mongodb_password_file)"/>
    <arg name="database" value="$(arg database)"/>
    <arg name="start_server" value="$(arg start_server)"/>
    <arg name="use_sim_time" value="$(arg use_sim_time)"/>
    <arg name="cloud_topic" value="$(arg cloud_topic)"/>
    <arg name="camera_frame" value="$(arg camera_frame)"/>
    <arg name="map_frame" value="$(arg map_frame)"/>
    <arg name="detector" value="false"/>
    <arg name="detection_mode" value="topic"/>
    <arg name="boxes_topic" value="$(arg boxes_topic)"/>
    <arg name="rviz" value="$(arg rviz)"/>
  </include>
</launch>
