"""The yolo node over a real ROS master: ~detect, topic mode with stamped boxes, bad
encodings answered with a clear error while the node keeps serving, class lists."""
import os
import subprocess
import threading

import cv2
import numpy as np
import pytest
import rospy
from sensor_msgs.msg import Image

from yolo_store.conversions.image import rgb_to_image
from yolo_store.msg import BoundingBoxes
from yolo_store.srv import Detect

from helpers import wait_for

DOG = '/usr/share/darknet/data/dog.jpg'
PERSON = '/usr/share/darknet/data/person.jpg'


def photo_msg(path, stamp, frame_id='head_rgbd_sensor_rgb_frame', encoding='bgr8'):
    rgb = np.ascontiguousarray(cv2.imread(path)[:, :, ::-1])
    msg = rgb_to_image(rgb, encoding='bgr8' if encoding in ('bgr8', 'mono8') else 'rgb8')
    if encoding == 'mono8':      # a real grey image as the camera's mono stream sends it
        grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        msg.data, msg.step, msg.encoding = grey.tobytes(), grey.shape[1], 'mono8'
    elif encoding in ('rgba8', 'bgra8'):
        order = cv2.COLOR_RGB2RGBA if encoding == 'rgba8' else cv2.COLOR_RGB2BGRA
        four = cv2.cvtColor(rgb, order)
        msg.data, msg.step, msg.encoding = four.tobytes(), four.shape[1] * 4, encoding
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    return msg


def detect_service(name, timeout=60):
    service = name + '/detect'
    rospy.wait_for_service(service, timeout=timeout)
    return rospy.ServiceProxy(service, Detect)


def test_detect_service_and_topic_mode(start_node, rospy_node):
    node = start_node('yolo_node', name='test_yolo_a', params={
        'image_topic': '/test_yolo_a_camera/image', 'input_width': 416, 'input_height': 416})
    detect = detect_service('/test_yolo_a')

    stamp = rospy.Time(1305031452, 791720000)      # an old stamp: boxes must keep it
    reply = detect(photo_msg(DOG, stamp)).boxes
    found = {b.Class for b in reply.bounding_boxes}
    assert {'dog', 'bicycle', 'car'} <= found
    assert reply.header.stamp == stamp and reply.image_header.stamp == stamp
    assert reply.header.frame_id == 'head_rgbd_sensor_rgb_frame'
    assert reply.image_header.frame_id == 'head_rgbd_sensor_rgb_frame'
    dog = max((b for b in reply.bounding_boxes if b.Class == 'dog'), key=lambda b: b.probability)
    assert 0.3 < dog.probability <= 1 and dog.id == 16
    assert dog.xmin < 200 and dog.ymax > 450 and 0 <= dog.xmin < dog.xmax <= 767 and dog.ymin < dog.ymax <= 575

    # With a subscriber, ~detections_image is the image with the boxes drawn, same stamp.
    drawn = []
    image_sub = rospy.Subscriber('/test_yolo_a/detections_image', Image, drawn.append)
    wait_for(lambda: image_sub.get_num_connections() > 0, 20, what='the detections image topic')
    detect(photo_msg(DOG, stamp))
    wait_for(lambda: drawn, 20, what='an image on /test_yolo_a/detections_image')
    image_sub.unregister()
    shown = np.frombuffer(drawn[0].data, np.uint8).reshape(drawn[0].height, drawn[0].width, 3)
    photo = np.ascontiguousarray(cv2.imread(DOG)[:, :, ::-1])
    assert drawn[0].header.stamp == stamp and drawn[0].encoding == 'rgb8' and shown.shape == photo.shape
    mid = (dog.ymin + dog.ymax) // 2
    assert (shown[mid, dog.xmin] != photo[mid, dog.xmin]).any()        # the dog's box edge is drawn
    inside = shown[dog.ymin + 20:dog.ymax - 20, dog.xmin + 20:dog.xmin + 60]
    assert (inside == photo[dog.ymin + 20:dog.ymax - 20, dog.xmin + 20:dog.xmin + 60]).mean() > 0.9

    # every colour encoding gives the same boxes
    for encoding in ('rgb8', 'rgba8', 'bgra8'):
        again = detect(photo_msg(DOG, stamp, encoding=encoding)).boxes
        assert [(b.Class, b.xmin, b.ymin, b.xmax, b.ymax) for b in again.bounding_boxes] == \
            [(b.Class, b.xmin, b.ymin, b.xmax, b.ymax) for b in reply.bounding_boxes]

    # an unsupported encoding is a clear error for the caller, and the node keeps serving
    with pytest.raises(rospy.ServiceException, match='unsupported image encoding "mono8"'):
        detect(photo_msg(DOG, stamp, encoding='mono8'))
    broken = photo_msg(DOG, stamp)
    broken.data = broken.data[:1000]
    with pytest.raises(rospy.ServiceException, match='image data has 1000 bytes'):
        detect(broken)
    column = rgb_to_image(np.full((576, 1, 3), 127, np.uint8))     # one pixel wide
    with pytest.raises(rospy.ServiceException,
                       match=r'bad image: image is 1x576 px \(width x height\), too small: width and height '
                             r'must be at least 2 px'):
        detect(column)
    assert node.running()
    assert {'dog', 'bicycle', 'car'} <= {b.Class for b in detect(photo_msg(DOG, stamp)).boxes.bounding_boxes}

    # topic mode: boxes on ~bounding_boxes stamped with each image's stamp
    received = []
    lock = threading.Lock()

    def on_boxes(msg):
        with lock:
            received.append(msg)

    sub = rospy.Subscriber('/test_yolo_a/bounding_boxes', BoundingBoxes, on_boxes)
    pub = rospy.Publisher('/test_yolo_a_camera/image', Image, queue_size=10)
    wait_for(lambda: pub.get_num_connections() > 0 and sub.get_num_connections() > 0, 20,
             what='topic connections to the yolo node')
    pub.publish(photo_msg(DOG, rospy.Time(100, 1), encoding='mono8'))   # skipped with a warning
    wait_for(lambda: 'image on /test_yolo_a_camera/image skipped' in node.log(), 30, what='the mono8 image skipped')
    pub.publish(photo_msg(PERSON, rospy.Time(200, 5), frame_id='camera_a'))
    wait_for(lambda: received, 30, what='boxes on /test_yolo_a/bounding_boxes')
    with lock:
        # Boxes for the mono8 image, had there been any, would have come first on this topic.
        assert len(received) == 1            # nothing for the mono8 image
        msg = received[0]
    assert msg.header.stamp == rospy.Time(200, 5) and msg.image_header.stamp == rospy.Time(200, 5)
    assert msg.header.frame_id == 'camera_a'
    assert {'person', 'horse', 'dog'} <= {b.Class for b in msg.bounding_boxes}
    sub.unregister()
    pub.unregister()
    assert node.running()
    log = node.log()
    assert 'unsupported image encoding "mono8"' in log and 'skipped' in log


def test_class_allow_and_deny_lists(start_node, rospy_node):
    start_node('yolo_node', name='test_yolo_b', params={
        'classes': ['dog', 'horse', 'person'], 'exclude_classes': ['person'], 'confidence_threshold': 0.5})
    detect = detect_service('/test_yolo_b')
    boxes = detect(photo_msg(PERSON, rospy.Time(3, 0))).boxes.bounding_boxes
    assert {b.Class for b in boxes} == {'dog', 'horse'}
    assert all(b.probability > 0.5 for b in boxes)


def test_bad_model_parameter_is_a_clear_fatal_error(start_node, rospy_node):
    node = start_node('yolo_node', name='test_yolo_c', params={'model': 'missing_model.onnx'})
    wait_for(lambda: not node.running(), 30, what='the node to exit')
    assert "model file 'missing_model.onnx' not found" in node.log()



@pytest.mark.e2e     # rostest of test/detector.test (launch/detector.launch)
def test_rostest_detector_interface(ros_master):
    """test/detector.test (launch/detector.launch with its config) through rostest."""
    result = subprocess.run(['rostest', '--reuse-master', 'yolo_store', 'detector.test'],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=dict(os.environ), timeout=150)
    out = result.stdout.decode(errors='replace')
    assert result.returncode == 0, out[-4000:]
    assert 'RESULT: SUCCESS' in out and '* TESTS: 2' in out, out[-4000:]
