"""darknet_ros's message types on the wire, built from yolo_store's own definitions.

``msg/BoundingBox.msg``, ``BoundingBoxes.msg`` and ``ObjectCount.msg`` have the fields of
``darknet_ros_msgs`` in the same order, so their md5sums are the same: ROS connects a
publisher and a subscriber when the md5sums agree (the type name is only compared for the
error text when they do not). The classes here are yolo_store's with darknet_ros's type
names, for publishing under darknet_ros's names without darknet_ros_msgs installed:
``rostopic type`` then shows ``darknet_ros_msgs/...`` and a darknet_ros client (C++ or
Python) subscribes as it would to darknet_ros itself.
"""
from yolo_store.msg import BoundingBox, BoundingBoxes, ObjectCount

PACKAGE = 'darknet_ros_msgs'

# md5sums of darknet_ros_msgs (release 1.1.5, the one with ObjectCount and image_header),
# computed from its .msg files; test/test_darknet_ros.py recomputes them.
MD5SUMS = {
    'BoundingBox': '6b8f03f076d75c692c40b501a56253e0',
    'BoundingBoxes': '004f6f4f48a741582d10735997905846',
    'ObjectCount': '123675bf4420958597b5a78cb3800a1f',
}


def _renamed(cls):
    """``cls`` with darknet_ros_msgs' type name (and its definition text naming it so, for
    rosbag and ``rostopic echo``); fields, md5sum and serialization are the original's."""
    name = cls._type.split('/')[1]
    text = cls._full_text.replace('MSG: yolo_store/', 'MSG: %s/' % PACKAGE)
    # No __slots__ of its own: genpy reads the fields from self.__slots__.
    return type(name, (cls,), {'_type': '%s/%s' % (PACKAGE, name), '_full_text': text})


DarknetBoundingBox = _renamed(BoundingBox)
DarknetBoundingBoxes = _renamed(BoundingBoxes)
DarknetObjectCount = _renamed(ObjectCount)
TYPES = {cls._type: cls for cls in (DarknetBoundingBox, DarknetBoundingBoxes, DarknetObjectCount)}

# ObjectCount.count is an int8.
MAX_COUNT = 127


def object_count(header, n):
    """darknet_ros's ``found_object`` message: ``n`` boxes in the image of ``header``
    (at most 127, the int8's limit)."""
    return DarknetObjectCount(header=header, count=min(int(n), MAX_COUNT))


def as_darknet(boxes):
    """A yolo_store BoundingBoxes as darknet_ros_msgs/BoundingBoxes (the same fields)."""
    return DarknetBoundingBoxes(header=boxes.header, image_header=boxes.image_header,
                                bounding_boxes=boxes.bounding_boxes)
