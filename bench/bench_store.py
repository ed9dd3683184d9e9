"""Storage benchmark: store and read-since latency at 1k, 10k and 100k stored arrays.

Prints ``store_ms_median_<N>``, ``store_ms_p99_<N>`` (one ArrayHistory.insert of a
10-box pom_Array, journaled, with id assignment) and ``read_since_ms_median_<N>``
(``iter_since`` of the 10 newest arrays, as the map node reads new arrays) for
N = 1000, 10000, 100000.  Goal: flat within 2x from 1k to 100k.
"""
import sys
import time

import bson
import genpy
import numpy as np

from yolo_store.msg import pom_Array, pom_msg
from yolo_store.storage.local_server import LocalServer
from yolo_store.storage.history import ArrayHistory, to_document

SIZES = (1000, 10000, 100000)
BOXES = 10
STORES = 500
READS = 100
FILL_BATCH = 1000


def make_array(seed):
    a = pom_Array()
    a.header.seq = seed
    a.header.stamp = genpy.Time(1700000000 + seed, 0)
    a.header.frame_id = 'map'
    for i in range(BOXES):
        m = pom_msg()
        m.header = a.header
        m.element_id = i
        m.label.name = 'cup'
        m.label.confidence = 0.8
        m.x, m.y, m.z = seed * 0.01, i * 0.1, 0.7
        m.lx, m.ly, m.lz = 0.1, 0.1, 0.2
        a.msgs.append(m)
    return a


def fill(store, first, last):
    """Insert ids first..last in insert_many batches (shallow copies of one document)."""
    template = to_document(make_array(0))
    for lo in range(first, last + 1, FILL_BATCH):
        hi = min(lo + FILL_BATCH - 1, last)
        store.insert_many([dict(template, _id=bson.ObjectId(), message_id=i) for i in range(lo, hi + 1)])


def main():
    server = LocalServer().start()
    store = ArrayHistory(server.uri)
    try:
        for n in SIZES:
            start = store.max_index() + 1
            t0 = time.perf_counter()
            fill(store, start, n)
            fill_s = time.perf_counter() - t0
            filled = n - start + 1
            store_ms = []
            for k in range(STORES):
                a = make_array(k)
                t = time.perf_counter()
                store.insert(a, inserted_by='/bench')
                store_ms.append((time.perf_counter() - t) * 1e3)
            read_ms = []
            for _ in range(READS):
                t = time.perf_counter()
                docs = list(store.iter_since(store.max_index() - 10))
                read_ms.append((time.perf_counter() - t) * 1e3)
                assert len(docs) == 10
            if filled > 0:
                print('store_fill_docs_per_s_%d: %.0f' % (n, filled / fill_s))
            print('store_ms_median_%d: %.2f' % (n, np.median(store_ms)))
            print('store_ms_p99_%d: %.2f' % (n, np.percentile(store_ms, 99)))
            print('read_since_ms_median_%d: %.2f' % (n, np.median(read_ms)))
            sys.stdout.flush()
    finally:
        store.close()
        server.cleanup()


if __name__ == '__main__':
    import benchdoc
    with benchdoc.recorded('store', 'bench_store.py', title='Storage'):
        main()
