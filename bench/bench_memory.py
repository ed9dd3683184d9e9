"""The map's memory over a 100,000-array history in the local server (SecantusDB).

1000 objects on a 0.5 m grid (5 classes), each array showing 10 of them, so every
object is seen in one array of 100 across the whole history; the arrays are fused as
the map node fuses them (``FusedMap.update``, the boxes kept in the sighting log);
10,000 trash entries (removals) spread over 30 days, a dozen in the last hour.

Prints ``history_ms_100000`` (``MapMemory.history`` of one object by id: its 20 newest
sightings and its removals), ``history_label_ms_100000`` (every object of a label,
200), ``history_from_arrays_ms_100000`` (one object of a map restored at start-up:
its sightings read from the stored arrays, at most ``history_max_arrays``) and
``changes_since_ms_100000`` (``MapMemory.changes('1h')``).  Goal: <= 50 ms for
``history_ms`` and ``changes_since_ms``.
"""
import sys
import threading
import time

import bson
import genpy
import numpy as np

from yolo_store.mapping.fusion import FusionConfig
from yolo_store.mapping.memory import MapMemory
from yolo_store.mapping.object_map import ObjectMap
from yolo_store.msg import pom_Array, pom_msg
from yolo_store.storage.history import ArrayHistory, to_document
from yolo_store.storage.local_server import LocalServer
from yolo_store.storage.object_store import ObjectStore

N = 100000
OBJECTS = 1000
BOXES = 10
LABELS = ('cup', 'book', 'bottle', 'laptop', 'mouse')
T0 = 1700000000.0
STEP_S = 0.5
TRASH = 10000
REPEAT = 7


def place(j):
    return (j % 40) * 0.5, (j // 40) * 0.5, 0.8


def make_array(i):
    a = pom_Array()
    a.message_id = i
    a.header.stamp = genpy.Time.from_sec(T0 + i * STEP_S)
    a.header.frame_id = 'map'
    for b in range(BOXES):
        j = (i * BOXES + b) % OBJECTS
        m = pom_msg()
        m.header = a.header
        m.label.name, m.label.confidence = LABELS[j % len(LABELS)], 0.8
        m.x, m.y, m.z = place(j)
        m.x += 0.002 * ((i // 100) % 5)      # a little jitter, as a detector's
        m.lx, m.ly, m.lz = 0.08, 0.08, 0.1
        a.msgs.append(m)
    return a


def median_ms(fn):
    times = []
    for _ in range(REPEAT):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1000.0 * float(np.median(times))


def main():
    server = LocalServer().start()
    history = ArrayHistory(server.uri)
    store = ObjectStore(server.uri, clock=lambda: T0 + N * STEP_S)
    try:
        t = time.perf_counter()
        the_map = ObjectMap(FusionConfig(min_times_seen=1), history, store, persist=False)
        memory = MapMemory(the_map, clock=lambda: T0 + N * STEP_S)
        assert the_map.restore(threading.Event())
        for lo in range(1, N + 1, 1000):
            arrays = [make_array(i) for i in range(lo, min(lo + 1000, N + 1))]
            history.insert_many([dict(to_document(a), _id=bson.ObjectId()) for a in arrays])
            for a in arrays:      # as ObjectMap.update_once fuses (without its saves)
                the_map.fused.update([a])
            memory.log_arrays(arrays)
        the_map._ready = True     # fused up to where the history ends
        print('memory_fill_s_100000: %.1f' % (time.perf_counter() - t))
        sys.stdout.flush()
        objs = the_map.fused.confirmed_objects()
        assert len(objs) == OBJECTS, len(objs)
        # Removals: copies of object documents, over 30 days up to now.
        now = T0 + N * STEP_S
        rng = np.random.default_rng(0)
        times = np.sort(now - rng.uniform(0, 30 * 86400, TRASH))
        docs = [dict(the_map.fused.object_document(objs[k % OBJECTS].id), _id='%d@%.6f' % (k + 5000, ts),
                     object_id=k + 5000, deleted_at=float(ts), removed_at=float(ts) - 1.0, reason='seen_empty',
                     through_message_id=N) for k, ts in enumerate(times)]
        store.trash.insert_many(docs)
        target = objs[OBJECTS // 2]
        h, _ = memory.history(str(target.id))
        assert len(h[0].sightings) == memory.history_limit, len(h[0].sightings)
        print('history_ms_%d: %.1f' % (N, median_ms(lambda: memory.history(str(target.id)))))
        hl, message = memory.history('cup')
        assert len([x for x in hl if x.in_map]) == OBJECTS // len(LABELS), message
        print('history_label_ms_%d: %.1f' % (N, median_ms(lambda: memory.history('cup'))))
        changes, message = memory.changes('1h')
        print('changes_since_ms_%d: %.1f' % (N, median_ms(lambda: memory.changes('1h'))))
        print('changes_since_count_1h: %d' % len(changes))
        sys.stdout.flush()
        restored = MapMemory(the_map, clock=lambda: now)     # an empty log: the arrays are read
        the_map.on_fused = memory.log_arrays
        h2, _ = restored.history(str(target.id))
        assert [s.message_id for s in h2[0].sightings] == [s.message_id for s in h[0].sightings][:len(h2[0].sightings)]
        t = time.perf_counter()
        for _ in range(3):
            restored.history(str(target.id))
        print("history_from_arrays_ms_%d: %.1f" % (N, (time.perf_counter() - t) / 3 * 1e3))
        print('history_from_arrays_sightings: %d' % len(h2[0].sightings))
    finally:
        history.close()
        store.close()
        server.cleanup()


if __name__ == '__main__':
    import benchdoc
    with benchdoc.recorded('memory', 'bench_memory.py', title='Memory: history and changes'):
        main()
