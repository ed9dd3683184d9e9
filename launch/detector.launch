<launch>
  <!-- The YOLO detector node "yolo": service yolo/detect and, with image_topic set,
       yolo/bounding_boxes for each image on that topic (names relative to the namespace).
       With darknet_ros_names:=true it stands in for darknet_ros: node "darknet_ros"
       publishing darknet_ros/bounding_boxes, darknet_ros/found_object and
       darknet_ros/detection_image with darknet_ros_msgs' types. -->
  <arg name="image_topic" default="" doc="image topic to detect on continuously; empty = service only"/>
  <arg name="model" default="yolov3-tiny.onnx" doc=".onnx or darknet .cfg (then also weights)"/>
  <arg name="weights" default=""/>
  <arg name="names" default=""/>
  <arg name="darknet_ros_names" default="false" doc="publish as darknet_ros does, as node darknet_ros"/>
  <!-- Empty = the value of config/detector.yaml. -->
  <arg name="confidence_threshold" default="" doc="objectness x class probability; empty = config/detector.yaml"/>
  <arg name="nms_iou" default="" doc="same-class overlap merged; empty = config/detector.yaml"/>
  <arg name="cross_class_nms_iou" default="" doc="cross-class overlap of which only the best stays; empty = config/detector.yaml"/>
  <arg name="classes" default="" doc="YAML list of the only classes reported, e.g. [cup, bottle]; empty = config/detector.yaml"/>
  <arg name="exclude_classes" default="" doc="YAML list of classes never reported; empty = config/detector.yaml"/>
  <arg name="threads" default="" doc="onnxruntime threads; empty = config/detector.yaml"/>
  <arg name="providers" default="" doc="YAML list of onnxruntime execution providers, e.g. [CUDAExecutionProvider]; empty = config/detector.yaml"/>

  <node pkg="yolo_store" type="yolo_node" name="$(eval 'darknet_ros' if darknet_ros_names else 'yolo')"
        output="screen" respawn="true" respawn_delay="2">
    <rosparam command="load" file="$(find yolo_store)/config/detector.yaml"/>
    <param name="image_topic" value="$(arg image_topic)"/>
    <param name="model" value="$(arg model)"/>
    <param name="weights" value="$(arg weights)"/>
    <param name="names" value="$(arg names)"/>
    <param name="darknet_ros_names" value="$(arg darknet_ros_names)"/>
    <param if="$(eval arg('confidence_threshold') != '')" name="confidence_threshold" type="double" value="$(arg confidence_threshold)"/>
    <param if="$(eval arg('nms_iou') != '')" name="nms_iou" type="double" value="$(arg nms_iou)"/>
    <param if="$(eval arg('cross_class_nms_iou') != '')" name="cross_class_nms_iou" type="double" value="$(arg cross_class_nms_iou)"/>
    <param if="$(eval arg('threads') != '')" name="threads" type="int" value="$(arg threads)"/>
    <rosparam if="$(eval arg('classes') != '')" param="classes" subst_value="true">$(arg classes)</rosparam>
    <rosparam if="$(eval arg('exclude_classes') != '')" param="exclude_classes" subst_value="true">$(arg exclude_classes)</rosparam>
    <rosparam if="$(eval arg('providers') != '')" param="providers" subst_value="true">$(arg providers)</rosparam>
  </node>
</launch>
