<launch>
  <!-- The database node (and, with start_server:=true, the local MongoDB-protocol
       server for the environment's data directory). -->
  <arg name="environment" default="default" doc="map environment (room); one data directory per environment"/>
  <arg name="mongodb_uri" default="mongodb://127.0.0.1:62345/?directConnection=true"/>
  <arg name="start_server" default="true" doc="start a local server (mongod if on PATH, else SecantusDB)"/>
  <arg name="data_dir" default="" doc="server data directory; empty = $ROS_HOME/yolo_store/ENVIRONMENT"/>

  <node if="$(arg start_server)" pkg="yolo_store" type="mongo_server" name="mongo_server"
        output="screen" required="true">
    <param name="mongodb_uri" value="$(arg mongodb_uri)"/>
    <param name="environment" value="$(arg environment)"/>
    <param name="data_dir" value="$(arg data_dir)"/>
  </node>

  <node pkg="yolo_store" type="database_node" name="database" output="screen" respawn="true">
    <rosparam command="load" file="$(find yolo_store)/config/database.yaml"/>
    <param name="mongodb_uri" value="$(arg mongodb_uri)"/>
    <param name="environment" value="$(arg environment)"/>
  </node>
</launch>
