<launch>
  <!-- The YOLO detector node "yolo": service /yolo/detect and, with image_topic set,
       /yolo/bounding_boxes for each image on that topic. -->
  <arg name="image_topic" default="" doc="image topic to detect on continuously; empty = service only"/>
  <arg name="model" default="yolov3-tiny.onnx" doc=".onnx or darknet .cfg (then also weights)"/>
  <arg name="weights" default=""/>
  <arg name="names" default=""/>

  <node pkg="yolo_store" type="yolo_node" name="yolo" output="screen" respawn="true" respawn_delay="2">
    <rosparam command="load" file="$(find yolo_store)/config/detector.yaml"/>
    <param name="image_topic" value="$(arg image_topic)"/>
    <param name="model" value="$(arg model)"/>
    <param name="weights" value="$(arg weights)"/>
    <param name="names" value="$(arg names)"/>
  </node>
</launch>
