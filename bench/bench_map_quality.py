"""Map quality of the fusion rules on real detections: how many objects, how many duplicates,
and whether the map depends on the order in which the frames came.

The history is the TUM fr1_desk sequence through the detector and lifting
(``test/tum_detections.py``, ground-truth camera poses), 573 arrays.  Each association
(``thesis``: the thesis's replacement rule; ``overlap``: the default) fuses it in four
orders: ``forward`` (as recorded), ``reverse``, ``every3`` (every 3rd frame, a camera at
10 Hz) and ``every3b`` (every 3rd frame from the second one).  Printed per association:

``map_objects_<a>``           objects in the fused map (confirmed or not)
``map_confirmed_<a>``         objects seen at least ``min_times_seen`` times (what the map shows)
``map_duplicates_<a>``        pairs of shown objects with the same label whose boxes overlap
    or whose centres are closer than 0.5 m (real neighbours count too: three books on
    a desk are three pairs), ``map_duplicates_all_<a>`` the same over every object
``map_labels_<a>``            shown objects per label
``map_times_seen_<a>``        how many objects were seen 1, 2, 3-9, 10-49, >= 50 times
``map_order_agreement_<a>_<order>``  one-to-one matching (same label, centres within
    0.25 m) of the shown objects of the forward map and of that order's map:
    matched / mean of the two counts (1.0: the same objects whatever the order)

and, for the default, the same figures without merges across classes
(``cross_class_min_iou`` 0), without hiding label twins (``label_twin_min_overlap`` 0)
and with it at 0.3 and 0.7, and with ``min_overlap`` 0.2 and 0.5 (the rules do not
hinge on the values).
"""
import collections
import itertools
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'test'))

from tum_detections import tum_pom_arrays  # noqa: E402
from yolo_store.fusion import FusedMap, FusionConfig, boxes_from_array  # noqa: E402

DUPLICATE_DISTANCE = 0.5    # m, as evaluate_map counts duplicates
AGREEMENT_DISTANCE = 0.25   # m
SEEN_BINS = ((1, 1), (2, 2), (3, 9), (10, 49), (50, None))


def orders(n):
    return {'forward': list(range(n)), 'reverse': list(range(n))[::-1],
            'every3': list(range(0, n, 3)), 'every3b': list(range(1, n, 3))}


def fuse(boxes, order, config):
    fused = FusedMap(config)
    for message_id, i in enumerate(order, 1):
        fused.update_boxes(message_id, boxes[i])
    return fused


def duplicates(objects):
    n = 0
    for a, b in itertools.combinations(objects, 2):
        if a.label != b.label:
            continue
        d = np.subtract(a.position, b.position)
        overlap = np.all(np.abs(d) < (np.add(a.size, b.size)) / 2)
        n += bool(overlap or np.linalg.norm(d) < DUPLICATE_DISTANCE)
    return n


def agreement(a, b):
    pairs = sorted((np.linalg.norm(np.subtract(p.position, q.position)), i, j)
                   for i, p in enumerate(a) for j, q in enumerate(b) if p.label == q.label)
    used_a, used_b = set(), set()
    for d, i, j in pairs:
        if d < AGREEMENT_DISTANCE and i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
    mean = (len(a) + len(b)) / 2
    return len(used_a) / mean if mean else 1.0


def seen_histogram(objects):
    parts = []
    for lo, hi in SEEN_BINS:
        count = sum(1 for o in objects if o.times_seen >= lo and (hi is None or o.times_seen <= hi))
        name = '%d' % lo if lo == hi else ('>=%d' % lo if hi is None else '%d-%d' % (lo, hi))
        parts.append('%s:%d' % (name, count))
    return ' '.join(parts)


def report(name, boxes, config):
    maps = {k: fuse(boxes, order, config) for k, order in orders(len(boxes)).items()}
    forward = maps['forward']
    shown = forward.confirmed_objects()
    print('map_objects_%s: %d' % (name, len(forward)))
    print('map_confirmed_%s: %d' % (name, len(shown)))
    print('map_duplicates_%s: %d' % (name, duplicates(shown)))
    print('map_duplicates_all_%s: %d' % (name, duplicates(forward.objects())))
    labels = collections.Counter(o.label for o in shown)
    print('map_labels_%s: %s' % (name, ', '.join('%s %d' % kv for kv in sorted(labels.items()))))
    print('map_times_seen_%s: %s' % (name, seen_histogram(forward.objects())))
    for k, fused in maps.items():
        if k != 'forward':
            other = fused.confirmed_objects()
            print('map_order_agreement_%s_%s: %.2f (%d and %d shown)'
                  % (name, k, agreement(shown, other), len(shown), len(other)))
    sys.stdout.flush()


def main():
    arrays = tum_pom_arrays(step=1)
    boxes = [boxes_from_array(a)[0] for a in arrays]
    print('map_arrays: %d' % len(boxes))
    report('thesis', boxes, FusionConfig(association='thesis'))
    report('overlap', boxes, FusionConfig(association='overlap'))
    report('overlap_no_cross_class', boxes, FusionConfig(association='overlap', cross_class_min_iou=0))
    report('overlap_no_label_twins', boxes, FusionConfig(association='overlap', label_twin_min_overlap=0))
    for twin in (0.3, 0.7):
        report('overlap_label_twin_%g' % twin, boxes, FusionConfig(association='overlap', label_twin_min_overlap=twin))
    for min_overlap in (0.2, 0.5):
        report('overlap_min_overlap_%g' % min_overlap, boxes,
               FusionConfig(association='overlap', min_overlap=min_overlap))


if __name__ == '__main__':
    main()
