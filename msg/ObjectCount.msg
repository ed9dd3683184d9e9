# Same fields as darknet_ros_msgs/ObjectCount: how many boxes the detector found in one image.
Header header
int8 count
