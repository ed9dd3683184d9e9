"""The boxes the map fused, in memory, for the history of an object (numpy, no rospy).

Reading an object's sightings back from the stored arrays costs a document per array
of its span (milliseconds each on a busy SecantusDB), so the map keeps a compact
copy of the newest ``capacity`` boxes it fused (54 bytes each: 500,000 boxes, 50,000
arrays of 10, are 27 MB): message id, stamp, label, centre, size, confidence.  A
question about one object is then a vectorized selection over it (the rule of
``history_query.sightings_in``); the part of an object's span older than the log
(a map restored at start-up has fused nothing yet) is read from the arrays.
"""
import threading

import numpy as np

from yolo_store.mapping.history_query import Sighting
from yolo_store.mapping.query import label_key


CELL = 1.0          # m, the xy cells an object's boxes are looked up in


def _cell_keys_ij(i, j):
    return (np.asarray(i, dtype=np.int64) << 32) + (np.asarray(j, dtype=np.int64) & 0xFFFFFFFF)


def _cell_keys(xy):
    ij = np.floor(np.asarray(xy, dtype=np.float64) / CELL).astype(np.int64)
    return _cell_keys_ij(ij[:, 0], ij[:, 1])


class SightingLog:
    def __init__(self, capacity=500000):
        self.capacity = max(1, int(capacity))
        self._lock = threading.Lock()
        self._codes = {}          # label key -> int16 code
        self._names = []          # code -> label as stored
        self._n = 0               # rows written (ring position = n % capacity)
        size = min(self.capacity, 4096)
        self._alloc(size)

    def _alloc(self, size):
        old = getattr(self, '_mid', None)
        fields = dict(_mid=(np.int32, ()), _t=(np.float64, ()), _lab=(np.int16, ()), _xyz=(np.float64, (3,)),
                      _size=(np.float32, (3,)), _conf=(np.float32, ()))
        for name, (dtype, shape) in fields.items():
            new = np.zeros((size,) + shape, dtype)
            if old is not None:
                new[:self._n] = getattr(self, name)[:self._n]
            setattr(self, name, new)

    def __len__(self):
        return min(self._n, self.capacity)

    @property
    def newest_message_id(self):
        if self._n == 0:
            return None
        return int(self._mid[(self._n - 1) % len(self._mid)])

    @property
    def oldest_message_id(self):
        """The first message id the log still holds whole (None when empty)."""
        if self._n == 0:
            return None
        if self._n <= self.capacity:
            return int(self._mid[0])
        return int(self._mid[self._n % self.capacity]) + 1   # that message may be cut

    def clear(self):
        with self._lock:
            self._n = 0

    def _code_of(self, label):
        key = label_key(label)
        code = self._codes.get(key)
        if code is None:
            code = self._codes[key] = len(self._names)
            self._names.append(label)
        return code

    def add(self, message_id, boxes):
        """The boxes (``fusion.Box``) of one fused message, ids ascending; a message id at or
        below the newest one means the history was replaced: the log starts again."""
        if not boxes:
            return
        with self._lock:
            newest = self.newest_message_id
            if newest is not None and int(message_id) <= newest:
                self._n = 0
            k = len(boxes)
            if self._n + k > len(self._mid) and len(self._mid) < self.capacity:
                self._alloc(min(self.capacity, max(2 * len(self._mid), self._n + k)))
            rows = (self._n + np.arange(k)) % len(self._mid)
            self._mid[rows] = int(message_id)
            self._t[rows] = [b.stamp_ns * 1e-9 for b in boxes]
            self._lab[rows] = [self._code_of(b.label) for b in boxes]
            self._xyz[rows] = [b.centre for b in boxes]
            self._size[rows] = [b.size for b in boxes]
            self._conf[rows] = [b.confidence for b in boxes]
            self._n += k

    def rows_of(self, label):
        """Rows of this label, grouped by xy cell (``CELL`` m): (rows, their sorted cell
        keys), to pass to ``find`` for many objects of one label."""
        with self._lock:
            code = self._codes.get(label_key(label))
            n = len(self)
            if code is None or n == 0:
                return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
            rows = np.flatnonzero(self._lab[:n] == code)
            keys = _cell_keys(self._xyz[rows, :2])
            order = np.argsort(keys, kind='stable')
            return rows[order], keys[order]

    def find(self, label, position, size, first_message_id, last_message_id, limit, rows=None):
        """(sightings newest first, at most ``limit``; how many there are in the log) of an
        object of ``label`` at ``position`` with ``size`` fused from messages
        ``first_message_id``..``last_message_id``; ``rows``: ``rows_of(label)``."""
        rows, keys = self.rows_of(label) if rows is None else rows
        # Only the cells the object's reach overlaps: a few searchsorted ranges.
        lo = np.floor((np.asarray(position[:2], dtype=np.float64) - np.asarray(size[:2])) / CELL).astype(np.int64)
        hi = np.floor((np.asarray(position[:2], dtype=np.float64) + np.asarray(size[:2])) / CELL).astype(np.int64)
        if (hi - lo + 1).prod() <= 64:
            ii, jj = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1), indexing='ij')
            wanted = _cell_keys_ij(ii.ravel(), jj.ravel())
            starts, stops = np.searchsorted(keys, wanted), np.searchsorted(keys, wanted, 'right')
            rows = np.concatenate([rows[a:b] for a, b in zip(starts, stops)])
        with self._lock:
            n = len(self)
            code = self._codes.get(label_key(label))
            rows = rows[rows < n]
            if len(rows) == 0 or code is None:
                return [], 0
            mid = self._mid[rows]
            # (rows of an earlier rows_of may have been written over since)
            keep = (mid >= int(first_message_id)) & (mid <= int(last_message_id)) & (self._lab[rows] == code)
            rows, mid = rows[keep], mid[keep]
            if len(rows):
                d = np.abs(self._xyz[rows] - np.asarray(position, dtype=np.float64))
                inside = (d <= np.asarray(size, dtype=np.float64)).all(axis=1)
                rows, mid = rows[inside], mid[inside]
            order = np.argsort(-mid, kind='stable')      # newest first
            total = len(rows)
            rows = rows[order[:int(limit)]]
            return [Sighting(int(self._mid[r]), float(self._t[r]), tuple(self._xyz[r].tolist()),
                             tuple(self._size[r].astype(float).tolist()), self._names[self._lab[r]],
                             float(self._conf[r])) for r in rows], total
