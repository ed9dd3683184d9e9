# Same fields as darknet_ros_msgs/BoundingBoxes.
Header header
Header image_header
BoundingBox[] bounding_boxes
