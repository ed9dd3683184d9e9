<launch>
  <!-- The whole yolo_store pipeline: local database (optional), detector,
       object mapping, database node, fused object map (and RViz). -->
  <arg name="environment" default="default" doc="map environment (room); one database per environment"/>
  <arg name="mongodb_uri" default="mongodb://127.0.0.1:62345/?directConnection=true"
       doc="server; with authentication name only the user: mongodb://USER@host:port/?authSource=admin"/>
  <arg name="mongodb_password_env" default="YOLO_STORE_MONGODB_PASSWORD" doc="environment variable with the password"/>
  <arg name="mongodb_password_file" default="" doc="file with the password instead"/>
  <arg name="start_server" default="true" doc="start a local MongoDB-protocol server"/>
  <arg name="cloud_topic" default="/hsrb/head_rgbd_sensor/depth_registered/rectified_points"/>
  <arg name="camera_frame" default="head_rgbd_sensor_rgb_frame"/>
  <arg name="map_frame" default="map"/>
  <arg name="rviz" default="false"/>
  <arg name="pipelined" default="true" doc="object mapping: detect the next cloud while the previous one is stored"/>

  <include file="$(find yolo_store)/launch/database.launch">
    <arg name="environment" value="$(arg environment)"/>
    <arg name="mongodb_uri" value="$(arg mongodb_uri)"/>
    <arg name="mongodb_password_env" value="$(arg mongodb_password_env)"/>
    <arg name="mongodb_password_file" value="$(arg mongodb_password_file)"/>
    <arg name="start_server" value="$(arg start_server)"/>
  </include>

  <include file="$(find yolo_store)/launch/detector.launch"/>

  <node pkg="yolo_store" type="object_mapping_node" name="object_mapping" output="screen" required="false">
    <rosparam command="load" file="$(find yolo_store)/config/object_mapping.yaml"/>
    <param name="cloud_topic" value="$(arg cloud_topic)"/>
    <param name="camera_frame" value="$(arg camera_frame)"/>
    <param name="map_frame" value="$(arg map_frame)"/>
    <param name="pipelined" value="$(arg pipelined)"/>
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
