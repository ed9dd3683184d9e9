<launch>
  <!-- The YOLO detector node "yolo": service /yolo/detect and, with image_topic set,
       /yolo/bounding_boxes for each image on that topic.  With darknet_ros_names:=true it
       stands in for darknet_ros: node "darknet_ros" publishing /darknet_ros/bounding_boxes,
       /darknet_ros/found_object and /darknet_ros/detection_image with darknet_ros_msgs' types. -->
  <arg name="image_topic" default="" doc="image topic to detect on continuously; empty = service only"/>
  <arg name="model" default="yolov3-tiny.onnx" doc=".onnx or darknet .cfg (then also weights)"/>
  <arg name="weights" default=""/>
  <arg name="names" default=""/>
  <arg name="darknet_ros_names" default="false" doc="publish as darknet_ros does, as node darknet_ros"/>

  <node pkg="yolo_store" type="yolo_node" name="$(eval 'darknet_ros' if darknet_ros_names else 'yolo')"
        output="screen" respawn="true" respawn_delay="2">
    <rosparam command="load" file="$(find yolo_store)/config/detector.yaml"/>
    <param name="image_topic" value="$(arg image_topic)"/>
    <param name="model" value="$(arg model)"/>
    <param name="weights" value="$(arg weights)"/>
    <param name="names" value="$(arg names)"/>
    <param name="darknet_ros_names" value="$(arg darknet_ros_names)"/>
  </node>
</launch>
