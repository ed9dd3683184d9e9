"""Object mapping node ``object_mapping``: organized colour cloud + YOLO boxes -> 3D
boxes in the map frame (a pom_Array per cloud), stored through the database node.

One cloud at a time: parse, detect (Detect service or BoundingBoxes topic), tf2
lookup of map <- cloud frame at the cloud's stamp, lift the boxes
(``yolo_store.mapping.lifting``), take GetMaxIndex + 1 as message id, store through
``database/store`` and wait for the acknowledgement, then publish the stored
array.  Clouds arriving meanwhile are dropped except the newest.  Every cloud
received gets a StageTiming message, skipped ones with a ``skipped`` stage.
"""
import ast
import re
import select
import socket
import threading
import time

import numpy as np
import rospy
import tf2_ros
from sensor_msgs.msg import PointCloud2

from yolo_store.mapping import lifting
from yolo_store.conversions.cloud import CloudError, cloud_to_arrays, limit_range
from yolo_store.detection.labels import canonical_label
from yolo_store.conversions.image import rgb_to_image
from yolo_store.msg import BoundingBoxes, Label, StageTiming, pom_Array, pom_msg
from yolo_store.node_params import ObjectMappingParams
from yolo_store.nodes.params import load_params
from yolo_store.nodes.timing_recorder import stage_timing
from yolo_store.srv import Detect, GetMaxIndex, StorePomArray
from yolo_store.conversions.transforms import transform_to_matrix

NODE_NAME = 'object_mapping'


class CloudSkipped(Exception):
    """The cloud cannot be processed; the text says why."""


def build_pom_array(results, boxes, header, map_frame, message_id=0):
    """pom_Array of the successfully lifted boxes.

    results: lifting.Lifted per box; boxes: the detector's BoundingBox per box
    (label and probability); header: the cloud's header (its stamp is used).
    """
    array = pom_Array()
    array.header.stamp = header.stamp
    array.header.frame_id = map_frame
    array.message_id = int(message_id)
    for r, b in zip(results, boxes):
        if not r.ok:
            continue
        m = pom_msg()
        m.header.stamp = header.stamp
        m.header.frame_id = map_frame
        m.element_id = len(array.msgs)
        m.label = Label(name=b.Class, confidence=float(b.probability))
        m.x, m.y, m.z = (float(v) for v in r.centre)
        m.lx, m.ly, m.lz = (float(v) for v in r.size)
        array.msgs.append(m)
    return array


def drop_implausible(result, camera, max_range):
    """Mark a lifted box that must not reach the map as dropped; True when it was.

    Dropped: a centre or size that is not finite, or a centre farther than
    ``max_range`` m from ``camera`` (the camera's position in the map frame).  The
    cloud's points beyond max_range are masked before lifting (``cloud.limit_range``);
    this catches what an estimate makes of the rest (its centre is pushed back along
    the view, so an object at the range's edge can end up beyond it).
    """
    if not result.ok:
        return False
    centre = np.asarray(result.centre, dtype=float)
    size = np.asarray(result.size, dtype=float)

    def text(v):
        return '(%s)' % ', '.join('%.3g' % x for x in v.ravel())

    with np.errstate(over='ignore', invalid='ignore'):
        if centre.shape != (3,) or not np.isfinite(centre).all():
            result.reason = 'centre %s is not finite' % text(centre)
        elif size.shape != (3,) or not np.isfinite(size).all():
            result.reason = 'size %s is not finite' % text(size)
        else:
            distance = float(np.linalg.norm(centre - np.asarray(camera, dtype=float)))
            if not distance <= max_range:
                result.reason = 'centre %s is %.3g m from the camera, beyond max_range %.1f m' % (
                    text(centre), distance, max_range)
    return not result.ok


def call_with_timeout(proxy, timeout, *args):
    """Call a rospy service with a wall-clock timeout (rospy has none).

    Returns the response; raises rospy.ROSException on timeout and
    rospy.ServiceException when the call fails.
    """
    box = {}

    def run():
        try:
            box['response'] = proxy.call(*args)
        except Exception as e:  # forwarded to the caller
            box['error'] = e

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(timeout)
    if t.is_alive():
        raise rospy.ROSException('no answer within %.1f s' % timeout)
    if 'error' in box:
        raise box['error']
    return box['response']


_SERVICE_ERROR = re.compile(r'responded with an error: (.*)\Z', re.DOTALL)
_REFUSED = 'service cannot process request: '      # rospy's prefix when the handler raised ServiceException
_HANDLER_FAILED = 'error processing request: '      # ... when the handler raised anything else


def service_error_text(error):
    """The error text a service answered with (rospy.ServiceException), None when the call
    failed otherwise (no connection, transport error)."""
    match = _SERVICE_ERROR.search(str(error))
    if match is None:
        return None
    text = match.group(1).strip()
    try:   # rospy formats the error bytes with %s: b'...'
        raw = ast.literal_eval(text)
        if isinstance(raw, bytes):
            text = raw.decode('utf-8', 'replace')
    except (ValueError, SyntaxError):
        pass
    return text


def detect_failure(name, error):
    """Why a Detect call to ``name`` that raised rospy.ServiceException failed, as a sentence."""
    text = service_error_text(error)
    if text is None:
        return 'call to detector %s failed: %s' % (name, error)
    if text.startswith(_REFUSED):
        reason = text[len(_REFUSED):]
        if reason.startswith('bad image: '):     # the yolo node's prefix
            reason = reason[len('bad image: '):]
        return 'detector %s refused the image: %s' % (name, reason)
    if text.startswith(_HANDLER_FAILED):
        return 'detector %s failed on the image: %s' % (name, text[len(_HANDLER_FAILED):])
    return 'detector %s answered with an error: %s' % (name, text)


class PersistentService:
    """A service client keeping one connection open (no master lookup and TCP set-up per
    call); a connection found closed by the server, or one that failed or timed out, is
    replaced by a fresh one on the next call."""

    def __init__(self, name, service_class):
        self.name, self.service_class = name, service_class
        self.proxy = rospy.ServiceProxy(name, service_class, persistent=True)

    def reset(self):
        old, self.proxy = self.proxy, rospy.ServiceProxy(self.name, self.service_class, persistent=True)
        try:
            old.close()   # a call abandoned after a timeout ends with an error in its thread
        except Exception:
            pass

    def _connected(self):
        transport = self.proxy.transport
        if transport is None or transport.socket is None:
            return False
        try:
            # An idle service connection has nothing to read: readable means the server closed it.
            readable, _, _ = select.select([transport.socket], [], [], 0)
        except (OSError, ValueError):
            readable = True
        if readable:
            self.reset()
            return False
        return True

    def call(self, timeout, *args):
        if not self._connected():
            self.proxy.wait_for_service(timeout=timeout)
        try:
            response = call_with_timeout(self.proxy, timeout, *args)
        except Exception:
            self.reset()
            raise
        transport = self.proxy.transport
        if transport is not None and transport.socket is not None and not getattr(transport, 'nodelay', False):
            # rospy leaves Nagle on for service connections: the tail of a large request
            # (an image) would wait for the server's delayed ACK.
            transport.socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            transport.nodelay = True
        return response


class ObjectMappingNode:
    def __init__(self):
        p = load_params(ObjectMappingParams, 'object_mapping')
        self.cloud_topic = p.cloud_topic
        self.camera_frame = p.camera_frame
        self.map_frame = p.map_frame
        self.detection_mode = p.detection_mode
        self.detect_service = p.detect_service
        self.detect_timeout = p.detect_timeout
        self.boxes_topic = p.boxes_topic
        self.tf_timeout = p.tf_timeout
        self.max_range = p.max_range
        self.estimator = p.estimator
        self.exclude_classes = set(p.exclude_classes)
        self.max_index_service = p.max_index_service
        self.store_service = p.store_service
        self.store_timeout = p.store_timeout
        self.params = p.lift

        self.tf_buffer = tf2_ros.Buffer(cache_time=rospy.Duration(30))
        self.tf_listener = tf2_ros.TransformListener(self.tf_buffer)
        self.detect_proxy = PersistentService(self.detect_service, Detect)
        self.max_index_proxy = PersistentService(self.max_index_service, GetMaxIndex)
        self.store_proxy = PersistentService(self.store_service, StorePomArray)
        self.array_pub = rospy.Publisher('pom_array', pom_Array, queue_size=10)
        self.timing_pub = rospy.Publisher('timing', StageTiming, queue_size=50)

        self._boxes_cond = threading.Condition()
        self._boxes = {}                   # image stamp (ns) -> BoundingBoxes, topic mode
        if self.detection_mode == 'topic':
            rospy.Subscriber(self.boxes_topic, BoundingBoxes, self._on_boxes, queue_size=20)

        self._cond = threading.Condition()
        self._pending = None               # newest cloud waiting for the worker
        self._worker = threading.Thread(target=self._work, name='object_mapping', daemon=True)
        self._worker.start()
        rospy.Subscriber(self.cloud_topic, PointCloud2, self._on_cloud, queue_size=2, buff_size=2 ** 24)
        rospy.loginfo('object_mapping: clouds from %s, detection by %s %s, estimator "%s", map frame "%s"',
                      rospy.resolve_name(self.cloud_topic), self.detection_mode,
                      self.detect_service if self.detection_mode == 'service' else self.boxes_topic,
                      self.estimator, self.map_frame)

    # ------------------------------------------------------------ input

    def _on_cloud(self, msg):
        with self._cond:
            dropped, self._pending = self._pending, msg
            self._cond.notify()
        if dropped is not None:
            rospy.logwarn('object_mapping: dropped cloud at %.3f (a newer one arrived while busy)',
                          dropped.header.stamp.to_sec())
            self._publish_timing(dropped.header, 0, [('skipped', 0.0)])

    def _on_boxes(self, msg):
        with self._boxes_cond:
            self._boxes[msg.image_header.stamp.to_nsec()] = msg
            while len(self._boxes) > 100:
                del self._boxes[min(self._boxes)]
            self._boxes_cond.notify_all()

    def _work(self):
        while not rospy.is_shutdown():
            with self._cond:
                while self._pending is None and not rospy.is_shutdown():
                    self._cond.wait(0.2)
                msg, self._pending = self._pending, None
            if msg is not None:
                try:
                    self.process(msg)
                except Exception as e:  # never let one cloud stop the node
                    rospy.logerr('object_mapping: cloud at %.3f failed: %s: %s',
                                 msg.header.stamp.to_sec(), type(e).__name__, e)
                    self._publish_timing(msg.header, 0, [('skipped', 0.0)])

    # ------------------------------------------------------------ processing

    def process(self, msg):
        """Process one cloud: returns the stored pom_Array or None when skipped."""
        stages = []
        t_start = time.perf_counter()
        t = t_start

        def stage(name):
            nonlocal t
            now = time.perf_counter()
            stages.append((name, (now - t) * 1e3))
            t = now

        stamp = msg.header.stamp
        frame = msg.header.frame_id or self.camera_frame
        try:
            if stamp.is_zero():
                # tf2 reads time 0 as "the latest transform": a pose from another moment
                raise CloudSkipped('cloud has stamp 0 (unset): the camera pose when it was taken cannot be '
                                   'looked up, and the latest transform would be a stale pose')
            try:
                xyz, rgb = cloud_to_arrays(msg, need_color=True)
            except CloudError as e:
                raise CloudSkipped(str(e))
            valid, absurd, far = limit_range(xyz, self.max_range)
            if not valid.any():
                if absurd or far:
                    raise CloudSkipped('cloud has no valid points within max_range %.1f m (of its %d x %d points '
                                       '%d are infinite or absurd, %d farther, the rest NaN)'
                                       % (self.max_range, msg.width, msg.height, absurd, far))
                raise CloudSkipped('cloud has no valid points (all %d x %d points are NaN)'
                                   % (msg.width, msg.height))
            if absurd:
                rospy.logwarn('object_mapping: cloud at %.3f has %d points with infinite or absurd coordinates '
                              '(beyond 1e19 m); they are ignored', stamp.to_sec(), absurd)
            if far:
                rospy.logdebug('object_mapping: cloud at %.3f: %d points beyond max_range %.1f m ignored',
                               stamp.to_sec(), far, self.max_range)
            stage('parse')
            boxes = [b for b in self._detect(msg.header, rgb) if b.Class not in self.exclude_classes]
            stage('detect')
            map_from_camera = self._lookup(frame, stamp)
            stage('transform')
            corners = [(b.xmin, b.ymin, b.xmax, b.ymax) for b in boxes]
            results = lifting.lift_boxes(xyz, corners, map_from_camera, self.estimator, self.params, valid,
                                         [canonical_label(b.Class) for b in boxes])
            for b, r in zip(boxes, results):
                if r.note:
                    rospy.logwarn('object_mapping: %s box: %s', b.Class, r.note)
                if drop_implausible(r, map_from_camera[:3, 3], self.max_range) or r.bad_box:
                    rospy.logwarn('object_mapping: dropped %s box (%.2f): %s', b.Class, b.probability, r.reason)
                elif not r.ok:   # a real box whose object the cloud does not show: no 3D box
                    rospy.loginfo('object_mapping: no 3D box for %s box (%.2f): %s', b.Class, b.probability, r.reason)
            array = build_pom_array(results, boxes, msg.header, self.map_frame)
            stage('lift')
            array = self._store(array)
            stage('store')
        except CloudSkipped as e:
            rospy.logwarn('object_mapping: skipped cloud at %.3f (frame "%s"): %s', stamp.to_sec(), frame, e)
            stage('skipped')
            stages.append(('total', (time.perf_counter() - t_start) * 1e3))
            self._publish_timing(msg.header, 0, stages)
            return None
        self.array_pub.publish(array)
        stages.append(('total', (time.perf_counter() - t_start) * 1e3))
        self._publish_timing(msg.header, array.message_id, stages)
        rospy.loginfo('object_mapping: cloud at %.3f: %d boxes -> %d stored as message %d (%s)',
                      stamp.to_sec(), len(boxes), len(array.msgs), array.message_id,
                      ', '.join('%s %.1f ms' % s for s in stages))
        return array

    def _detect(self, header, rgb):
        if self.detection_mode == 'topic':
            key = header.stamp.to_nsec()
            deadline = time.monotonic() + self.detect_timeout
            with self._boxes_cond:
                while key not in self._boxes:
                    left = deadline - time.monotonic()
                    if left <= 0 or rospy.is_shutdown():
                        raise CloudSkipped('no BoundingBoxes with image_header.stamp %.3f on %s within %.1f s'
                                           % (header.stamp.to_sec(), rospy.resolve_name(self.boxes_topic),
                                              self.detect_timeout))
                    self._boxes_cond.wait(min(left, 0.1))
                return list(self._boxes.pop(key).bounding_boxes)
        image = rgb_to_image(rgb, header, 'rgb8')
        deadline = time.monotonic() + self.detect_timeout
        name = rospy.resolve_name(self.detect_service)
        try:
            response = self.detect_proxy.call(max(0.1, deadline - time.monotonic()), image)
        except rospy.ServiceException as e:
            raise CloudSkipped(detect_failure(name, e))
        except rospy.ROSException as e:
            raise CloudSkipped('detector %s not answering within %.1f s: %s' % (name, self.detect_timeout, e))
        return list(response.boxes.bounding_boxes)

    def _lookup(self, frame, stamp):
        try:
            tf = self.tf_buffer.lookup_transform(self.map_frame, frame, stamp, rospy.Duration(self.tf_timeout))
        except (tf2_ros.LookupException, tf2_ros.ConnectivityException,
                tf2_ros.ExtrapolationException, tf2_ros.TransformException) as e:
            hint = ''
            if 'does not exist' in str(e):
                # tf2 drops transforms containing NaN (its TF_NAN_INPUT error), so such a
                # frame looks unknown here
                hint = ' (if it is broadcast: tf2 ignores transforms containing NaN, see TF_NAN_INPUT)'
            raise CloudSkipped('no transform %s <- %s at the cloud stamp %.3f within %.2f s: %s%s'
                               % (self.map_frame, frame, stamp.to_sec(), self.tf_timeout, str(e).strip(), hint))
        m = transform_to_matrix(tf)
        problem = lifting.transform_problem(m)
        if problem:
            raise CloudSkipped('transform %s <- %s: %s' % (self.map_frame, frame, problem))
        return m

    def _store(self, array):
        try:
            max_index = self.max_index_proxy.call(self.store_timeout).max_index
            array.message_id = max_index + 1
            reply = self.store_proxy.call(self.store_timeout, array)
        except (rospy.ROSException, rospy.ServiceException) as e:
            raise CloudSkipped('database %s / %s not answering within %.1f s, %d boxes not stored: %s'
                               % (rospy.resolve_name(self.max_index_service), rospy.resolve_name(self.store_service),
                                  self.store_timeout, len(array.msgs), e))
        if not reply.success:
            raise CloudSkipped('database refused the array (%d boxes): %s' % (len(array.msgs), reply.message))
        array.message_id = reply.message_id
        return array

    def _publish_timing(self, header, message_id, stages):
        self.timing_pub.publish(stage_timing(header.stamp, header.frame_id, message_id, stages))


def main():
    rospy.init_node(NODE_NAME)
    ObjectMappingNode()
    rospy.spin()
