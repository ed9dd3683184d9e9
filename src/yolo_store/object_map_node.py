"""Node ``object_map``: the fused object map, its RViz markers and its services.

Reads the stored pom_Arrays from the database (``MessageStore.iter_since``: only
messages newer than the last fused one), fuses them (``yolo_store.fusion``),
keeps the fused objects in the ``objects`` collection (``yolo_store.map_store``)
so a restart restores the map at once, and publishes the markers
(``yolo_store.markers``) latched on ``/yolo_store/markers``, re-published at a
rate.  It polls the database at ``poll_rate`` and wakes at once when the mapping
node announces a stored array on ``/yolo_store/pom_array``.

Every change of the map goes through ``_commit``, which saves it and publishes
the markers; services that change the map (delete, clear) and evidence steps
that remove objects use the same path.
"""
import threading
import time

import pymongo.errors
import rospy
from geometry_msgs.msg import Point, Vector3
from visualization_msgs.msg import MarkerArray

from yolo_store.fusion import FusedMap, FusionConfig, FusionConfigError, UpdateResult
from yolo_store.map_store import MapStore
from yolo_store.markers import MarkerBuilder
from yolo_store.msg import MapObject, pom_Array
from yolo_store.srv import GetObjects, GetObjectsResponse
from yolo_store.store import MessageStore

FUSION_PARAMS = ('confidence_threshold', 'excluded_classes', 'sphere_classes', 'cylinder_classes',
                 'shape_scale', 'weight_increment', 'match_radius_factor', 'merge_across_classes',
                 'confusable_classes')
DB_ERRORS = (pymongo.errors.PyMongoError, OSError)


def short_error(error):
    # pymongo appends its whole topology description; the first part says what happened.
    text = str(error).split(', Timeout:')[0].split(' (configured timeouts')[0]
    return text if len(text) < 200 else text[:197] + '...'


def ns_to_time(ns):
    return rospy.Time(int(ns // 1000000000), int(ns % 1000000000))


def to_map_object(obj, shape):
    return MapObject(id=obj.id, label=obj.label, label_share=obj.label_share,
                     position=Point(*obj.position), size=Vector3(*obj.size), shape=shape,
                     weight=obj.weight, belief=1.0, times_seen=obj.times_seen,
                     first_seen=ns_to_time(obj.first_seen_ns), last_seen=ns_to_time(obj.last_seen_ns),
                     removed=False)


class _OnceLogger:
    """The store's warnings (unreadable documents) on rosout, each text once."""

    def __init__(self):
        self._seen = set()

    def warning(self, fmt, *args):
        text = fmt % args if args else fmt
        if text not in self._seen:
            self._seen.add(text)
            rospy.logwarn('object_map: %s', text)

    info = debug = error = warning


class ObjectMapNode:
    def __init__(self):
        p = lambda name, default: rospy.get_param('~' + name, default)  # noqa: E731
        self.uri = p('mongodb_uri', 'mongodb://127.0.0.1:62345/?directConnection=true')
        self.database = p('database', 'message_store')
        self.collection = p('collection', 'message_store')
        self.objects_collection = p('objects_collection', 'objects')
        self.map_frame = p('map_frame', 'map')
        self.poll_rate = float(p('poll_rate', 2.0))
        self.publish_rate = float(p('publish_rate', 1.0))
        self.max_arrays_per_update = int(p('max_arrays_per_update', 2000))
        self.persist = bool(p('persist', True))
        self.retry_s = float(p('db_retry_s', 2.0))
        fusion_params = {k: rospy.get_param('~' + k) for k in FUSION_PARAMS if rospy.has_param('~' + k)}
        try:
            self.config = FusionConfig.from_dict(fusion_params)
        except (FusionConfigError, TypeError) as e:
            rospy.logerr('object_map: bad fusion parameters (%s); using the defaults', e)
            self.config = FusionConfig()
        if self.poll_rate <= 0 or self.publish_rate <= 0:
            rospy.logwarn('object_map: poll_rate and publish_rate must be > 0; using 2 and 1 Hz')
            self.poll_rate, self.publish_rate = 2.0, 1.0

        self.lock = threading.RLock()
        self.fused = FusedMap(self.config)
        self.markers = MarkerBuilder(self.map_frame, self.config.shape_scale,
                                     alpha=float(p('marker_alpha', 0.8)),
                                     text_height=float(p('text_height', 0.06)))
        self.history = MessageStore(self.uri, self.database, self.collection, logger=_OnceLogger())
        self.map_store = MapStore(self.uri, self.database, self.objects_collection)
        self.arrays_read = 0           # documents of the message history read since start
        self._pending = UpdateResult()  # changes not yet saved (the database was away)
        self._rewrite = False          # the stored map is unusable: rewrite it entirely
        self._wake = threading.Event()

        self.marker_pub = rospy.Publisher('/yolo_store/markers', MarkerArray, queue_size=1, latch=True)
        rospy.Service('~get_objects', GetObjects, self.handle_get_objects)
        rospy.Subscriber('/yolo_store/pom_array', pom_Array, lambda _msg: self._wake.set(), queue_size=10)

    # ---- start-up ------------------------------------------------------------------
    def restore(self):
        """Load the stored map (or rebuild it from the history); blocks until the DB answers."""
        while not rospy.is_shutdown():
            try:
                state, docs = self.map_store.load() if self.persist else (None, [])
                break
            except DB_ERRORS as e:
                rospy.logwarn_throttle(10, 'object_map: database %s not reachable (%s); retrying' % (self.uri, short_error(e)))
                rospy.sleep(self.retry_s)
        else:
            return
        if state is None:
            rospy.loginfo('object_map: no stored map in %s.%s; fusing the whole message history',
                          self.database, self.objects_collection)
            self._rewrite = self.persist
            return
        try:
            fused = FusedMap.from_documents(self.config, state, docs)
        except (ValueError, KeyError, TypeError) as e:
            rospy.logwarn('object_map: stored map not usable (%s); rebuilding it from the message history', e)
            self._rewrite = True
            return
        with self.lock:
            self.fused = fused
        rospy.loginfo('object_map: restored %d objects fused through message_id %d from %s.%s',
                      len(fused), fused.last_message_id, self.database, self.objects_collection)

    # ---- the update loop -----------------------------------------------------------
    def read_new_arrays(self):
        """pom_Arrays stored after the last fused message (at most max_arrays_per_update)."""
        arrays = []
        for msg in self.history.iter_since(self.fused.last_message_id, as_messages=True):
            self.arrays_read += 1
            arrays.append(msg)
            if len(arrays) >= self.max_arrays_per_update:
                break
        return arrays

    def update_once(self):
        """Fuse what is new, save, publish; returns the number of arrays fused."""
        arrays = self.read_new_arrays()
        if not arrays:
            if self._pending.changed or self._pending.removed or self._rewrite:
                self._commit(UpdateResult())
            return 0
        with self.lock:
            result = self.fused.update(arrays)
        for message_id, problem in result.problems[:20]:
            rospy.logwarn('object_map: message_id %d: %s (box left out)', message_id, problem)
        if result.arrays:
            rospy.loginfo('object_map: fused %d arrays through message_id %d (%d boxes, %d filtered): '
                          '%d objects; %d history documents read since start',
                          result.arrays, self.fused.last_message_id, result.boxes, result.filtered,
                          len(self.fused), self.arrays_read)
        self._commit(result)
        return result.arrays

    def _commit(self, result):
        """Save the changes of ``result`` (and any not saved before), then publish the markers."""
        self._pending.merge(result)
        if result.changed or result.removed:
            self.publish_markers()
        if not self.persist:
            self._pending = UpdateResult()
            return
        with self.lock:
            state = self.fused.state_document()
            if self._rewrite:
                docs = self.fused.object_documents()
            else:
                docs = [self.fused.object_document(i) for i in sorted(self._pending.changed)
                        if self.fused.get(i) is not None]
            removed = sorted(self._pending.removed)
        try:
            if self._rewrite:
                self.map_store.replace_all(state, docs)
            else:
                self.map_store.save(state, docs, removed)
        except DB_ERRORS as e:
            rospy.logwarn_throttle(10, 'object_map: could not save the map (%s); will retry' % short_error(e))
            return
        self._pending = UpdateResult()
        self._rewrite = False

    def publish_markers(self, _event=None):
        with self.lock:
            array = self.markers.build(self.fused.objects(), self.fused.shape_of)
        self.marker_pub.publish(array)

    # ---- services ------------------------------------------------------------------
    def handle_get_objects(self, _req):
        with self.lock:
            objects = [to_map_object(o, self.fused.shape_of(o)) for o in self.fused.objects()]
        return GetObjectsResponse(objects=objects)

    # ---- main loop -----------------------------------------------------------------
    def spin(self):
        self.restore()
        if rospy.is_shutdown():
            return
        self.publish_markers()
        rospy.Timer(rospy.Duration(1.0 / self.publish_rate), self.publish_markers)
        period = 1.0 / self.poll_rate
        while not rospy.is_shutdown():
            try:
                fused = self.update_once()
            except DB_ERRORS as e:
                rospy.logwarn_throttle(10, 'object_map: database %s not reachable (%s); retrying' % (self.uri, short_error(e)))
                fused = 0
                time.sleep(min(period, self.retry_s))
            if fused >= self.max_arrays_per_update:
                continue            # more are waiting: read on at once
            self._wake.wait(period)
            self._wake.clear()


def main():
    rospy.init_node('object_map')
    node = ObjectMapNode()
    node.spin()
