"""The map's memory, without ROS: where its objects are in words, the horizontal
surfaces seen in the clouds, each object's sightings and removals, and what changed
since a time; over a ``object_map.ObjectMap`` (read under its lock, never changed).

It keeps the boxes the map fuses (``sighting_log``, fed by ``ObjectMap.on_fused``), so
an object's history reads no stored array unless it is older than the log.
The object_map node hands it every ``plane_period_s``-th cloud in the map frame
(``add_cloud``); the planes found (``relations.horizontal_planes``) are merged with
those of earlier clouds, so the support of an object the detector has no class for
(a desk, a shelf, a counter) is known.  The cost is bounded: one cloud per period,
downsampled as for the evidence, at most ``MAX_PLANES`` planes.
"""
import re
import threading
import time

from yolo_store.detection.labels import suggestions, user_label
from yolo_store.mapping import history_query as hq
from yolo_store.mapping import relations
from yolo_store.mapping.fusion import boxes_from_array
from yolo_store.mapping.object_map import NOT_LOADED
from yolo_store.mapping.sighting_log import SightingLog
from yolo_store.mapping.query import QueryError, attribute, label_key, run_query
from yolo_store.storage import recall

MAX_PLANES = 20
SURFACE_WORDS = ('surface', 'plane', 'floor')


class MapMemory:
    def __init__(self, object_map, params=relations.RelationParams(), plane_period_s=2.0,
                 history_limit=20, history_max_arrays=2000, clock=time.time, log_capacity=500000):
        self.map = object_map
        self.params = params.check()
        self.plane_period_s = float(plane_period_s)
        self.history_limit = int(history_limit)
        self.history_max_arrays = int(history_max_arrays)
        self.clock = clock
        self._planes = []
        self._planes_lock = threading.Lock()
        self._last_cloud = None
        self.log = SightingLog(log_capacity)
        object_map.on_fused = self.log_arrays

    def log_arrays(self, arrays):
        """Keep the boxes of fused arrays that the fusion took (``sighting_log``)."""
        cfg = self.map.config
        for a in arrays:
            boxes, _ = boxes_from_array(a)
            self.log.add(int(a.message_id), [b for b in boxes if b.label not in cfg.exclude_classes
                                             and b.confidence >= cfg.confidence_threshold])

    def sightings(self, label, position, size, first_message_id, last_message_id, limit, rows=None):
        """(sightings newest first, complete): from the log, and for the part of the span
        older than the log from the stored arrays (``recall.recent_sightings``)."""
        found, total = self.log.find(label, position, size, first_message_id, last_message_id, limit, rows)
        oldest = self.log.oldest_message_id
        if oldest is not None and oldest <= first_message_id:
            return found, total <= limit
        if len(found) >= limit:
            return found, False
        last = last_message_id if oldest is None else min(last_message_id, oldest - 1)
        more, complete = recall.recent_sightings(self.map.history, label, position, size, first_message_id, last,
                                                 limit - len(found), self.history_max_arrays)
        return found + more, complete

    # ---- surfaces --------------------------------------------------------------------
    def wants_cloud(self, stamp_s):
        """Whether a cloud of this stamp is to be searched for planes (one per period)."""
        return self._last_cloud is None or not (0 <= stamp_s - self._last_cloud < self.plane_period_s)

    def add_cloud(self, xyz_map, stamp_s):
        """Search an organized cloud in the map frame (H, W, 3) for horizontal planes."""
        self._last_cloud = float(stamp_s)
        found = relations.horizontal_planes(relations.upward_points(xyz_map, self.params.max_tilt_deg), self.params)
        with self._planes_lock:
            self._planes = relations.merge_planes(self._planes, found, self.params.support_tolerance, MAX_PLANES)
        return found

    def planes(self):
        with self._planes_lock:
            return list(self._planes)

    # ---- where objects are -----------------------------------------------------------
    def _map_objects(self):
        m = self.map
        with m.lock:
            return m.fused.objects() if m.include_unconfirmed else m.fused.confirmed_objects()

    def _known(self, objs):
        return sorted({str(attribute(o, 'label', '')) for o in objs}) + list(self.map.known_labels)

    def place(self, obj, objs=None, planes=None, with_next_to=True):
        objs = relations.Boxes(self._map_objects()) if objs is None else objs
        return relations.describe(obj, objs, self.planes() if planes is None else planes, self.params, with_next_to)

    def query(self, mode, label, point, radius, k, reference_label, support_label=''):
        """``ObjectMap.query`` restricted to objects on ``support_label`` (a label, or
        "surface"/"floor"), with where each answer is in words:
        (QueryResult, [(obj, shape, belief)], [place])."""
        m = self.map
        objs, planes = self._map_objects(), self.planes()
        known = self._known(objs)
        support = str(support_label).strip()
        with m.lock:
            r = run_query(objs, mode, label, point, radius, k, reference_label, known_labels=known)
            if support:
                # Filtered after ranking over the whole map (references too), then cut to k.
                on = {id(o) for o in self._on(objs, planes, support)}
                if k:
                    every = max(len(objs), 1) if str(mode).strip().lower() in ('nearest', 'relative') else 0
                    r = run_query(objs, mode, label, point, radius, every, reference_label, known_labels=known)
                keep = [i for i, o in enumerate(r.objects) if id(o) in on][:int(k) or None]
                r.objects, r.distances = [r.objects[i] for i in keep], [r.distances[i] for i in keep]
                r.message = re.sub(r'^\d+', str(len(keep)), r.message) + ' on %s' % (
                    support if label_key(support) in SURFACE_WORDS else 'a ' + support)
            found = [(o, m.fused.shape_of(o), m.tracker.probability(o)) for o in r.objects]
        boxes = relations.Boxes(objs)
        return r, found, [self.place(o, boxes, planes) for o in r.objects]

    def _on(self, objs, planes, support_label):
        key = label_key(support_label)
        boxes = relations.Boxes(objs)
        if key in SURFACE_WORDS:
            def standing(o):
                below, plane = relations.support_of(o, boxes, planes, self.params)
                return plane is not None and (key != 'floor' or abs(plane.z) <= relations.FLOOR_HEIGHT)
            return [o for o in objs if standing(o)]
        found = user_label(support_label, self._known(objs))
        if found is None:
            close = suggestions(support_label, self._known(objs))
            raise QueryError('unknown support label %r%s (or "surface", "floor")'
                             % (support_label, '; did you mean: %s' % ', '.join(close) if close else ''))
        return [o for o in objs if relations.on_label(o, boxes, found, planes, self.params)]

    # ---- the past ----------------------------------------------------------------------
    def _check_ready(self):
        if not self.map.ready:
            raise NotReady(self.map.not_ready_message())

    def history(self, target, limit=0):
        """Histories (``history_query.ObjectHistory``) of an object id or of every object
        of a label, in the map and gone; (histories, message).  QueryError for an
        unknown id or label, NotReady before the map is loaded; DB errors pass."""
        self._check_ready()
        limit = int(limit) or self.history_limit
        text = str(target).strip()
        if not text:
            raise QueryError('history of what? give an object id or a label')
        objs, planes = self._map_objects(), self.planes()
        boxes = relations.Boxes(objs)
        trash = self.map.object_store.trash
        if text.lstrip('-').isdigit():
            wanted = int(text)
            present = [o for o in objs if o.id == wanted]
            gone_docs = recall.trash_of(trash, [wanted])
            if not present and not gone_docs:
                raise QueryError('no object with id %d in the map or among the removed ones' % wanted)
            what = 'object %d' % wanted
        else:
            known = self._known(objs)
            label = user_label(text, known)
            if label is None:
                close = suggestions(text, known)
                raise QueryError("unknown label %r%s" % (text, '; did you mean: %s' % ', '.join(close) if close else ''))
            key = label_key(label)
            present = [o for o in objs if label_key(o.label) == key]
            gone_docs = [d for d in recall.trash_of(trash, label=label)]
            what = label
        out = []
        rows = {}
        for o in sorted(present, key=lambda o: o.id):
            if o.label not in rows:
                rows[o.label] = self.log.rows_of(o.label)
            s, complete = self.sightings(o.label, o.position, o.size, o.first_message_id, o.last_message_id, limit,
                                         rows[o.label])
            removals = hq.removals_from_trash([d for d in gone_docs if int(d.get('object_id', -1)) == o.id])
            out.append(hq.object_history(o, s, removals, True, complete, self.place(o, boxes, planes)))
        present_ids = {o.id for o in present}
        by_id = {}
        for d in gone_docs:
            if int(d.get('object_id', -1)) not in present_ids:
                by_id.setdefault(int(d['object_id']), []).append(d)
        for object_id, docs in sorted(by_id.items()):
            last = max(docs, key=lambda d: float(d.get('deleted_at', 0)))
            try:
                p, z = hq.vec3(last['position'], 'position'), hq.vec3(last['size'], 'size')
                if last['label'] not in rows:
                    rows[last['label']] = self.log.rows_of(last['label'])
                s, complete = self.sightings(last['label'], p, z, int(last['first_message_id']),
                                             int(last['last_message_id']), limit, rows[last['label']])
            except (KeyError, TypeError, ValueError, QueryError):
                s, complete = [], False
            ghost = dict(last, id=object_id)
            out.append(hq.object_history(ghost, s, hq.removals_from_trash(docs), False, complete,
                                         # what it stood on; its neighbours now may be its successor
                                         self.place(ghost, boxes, planes, with_next_to=False)))
        in_map = sum(h.in_map for h in out)
        return out, '%s: %d in the map, %d gone' % (what, in_map, len(out) - in_map)

    def changes(self, since, now_s=None):
        """(changes since ``since`` ("2h", an ISO time), message); NotReady before the map
        is loaded, QueryError for a bad time; DB errors pass."""
        self._check_ready()
        now_s = self.clock() if now_s is None else now_s
        since_s = hq.parse_since(since, now_s)
        if since_s > now_s:
            raise QueryError('since %s is in the future (now %s)' % (hq.clock_text(since_s), hq.clock_text(now_s)))
        objs = self._map_objects()
        removals = hq.removals_from_trash(recall.trash_since(self.map.object_store.trash, since_s))
        changes = hq.changes_since(objs, removals, since_s)
        counts = {k: sum(c.kind == k for c in changes) for k in ('appeared', 'moved', 'removed')}
        return changes, 'since %s: %d appeared, %d moved, %d removed' % (
            hq.clock_text(since_s), counts['appeared'], counts['moved'], counts['removed'])


class NotReady(RuntimeError):
    """The map is not loaded yet (the text starts with ``NOT_LOADED``)."""


__all__ = ['MapMemory', 'NotReady', 'NOT_LOADED']
