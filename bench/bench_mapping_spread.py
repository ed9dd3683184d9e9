"""Consistency of the two lifting estimators on TUM fr1/desk (every frame, real detector,
ground-truth poses as map <- camera).

For each static object seen in at least 10 frames (grouped by label and position):
``mapping_spread_cm_<object>_<estimator>`` is the median distance of its centres from
their median over the detections both estimators lifted (``_own`` over all detections
that estimator lifted), and ``mapping_lifted_pct_<label>_<estimator>`` the share of a
label's detections the estimator turned into a 3D box.
"""
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'test'))
from helpers import shared_data  # noqa: E402
from yolo_store.mapping import lifting
from yolo_store.evaluation import lifting_spread  # noqa: E402
from yolo_store.detection.detector import Detector  # noqa: E402

LABELS = {'keyboard', 'tvmonitor', 'laptop', 'cup', 'mouse', 'chair', 'book'}


def main(step=1):
    obs = lifting_spread.observe_sequence(shared_data('tum_fr1_desk'), Detector(conf_threshold=0.35),
                                        step=step, labels=LABELS)
    groups = lifting_spread.group_objects(obs, min_count=10)
    seen = {}
    for label, n, row in lifting_spread.spread_table(obs, groups):
        seen[label] = seen.get(label, 0) + 1
        name = '%s_%d' % (label, seen[label])
        print('mapping_spread_frames_%s: %d' % (name, n))
        for e in lifting.ESTIMATORS:
            common, own, count = row[e]
            print('mapping_spread_cm_%s_%s: %.1f' % (name, e, common * 100))
            print('mapping_spread_cm_%s_%s_own: %.1f' % (name, e, own * 100))
            print('mapping_spread_detections_%s_%s_own: %d' % (name, e, count))
    for label, frac in lifting_spread.lifted_fraction(obs).items():
        for e in lifting.ESTIMATORS:
            print('mapping_lifted_pct_%s_%s: %.0f' % (label.replace(' ', '_'), e, frac[e] * 100))


def layout(figures, lines):
    """doc/benchmarks.md: the spread per object and the lifted share per label, both estimators."""
    import re
    import benchdoc
    est = lifting.ESTIMATORS
    rows = ['Spread of the centres (median distance from their median, on the detections both',
            'estimators lifted):', '',
            '| object (detections) | %s |' % ' | '.join('`%s`' % e for e in est), '|---|' + '---|' * len(est)]
    for key, n in figures.items():
        m = re.match(r'mapping_spread_frames_(.+)_(\d+)$', key)
        if m:
            name = '%s_%s' % m.groups()
            rows.append('| %s %s (%s) | %s |' % (m.group(1), m.group(2), n, ' | '.join(
                '%s cm' % figures.get('mapping_spread_cm_%s_%s' % (name, e), '') for e in est)))
    rows += ['', 'Share of the detections turned into a 3D box:', '',
             '| label | %s |' % ' | '.join('`%s`' % e for e in est), '|---|' + '---|' * len(est)]
    labels = []
    for key in figures:
        m = re.match(r'mapping_lifted_pct_(.+)_(%s)$' % '|'.join(est), key)
        if m and m.group(1) not in labels:
            labels.append(m.group(1))
    for label in labels:
        rows.append('| %s | %s |' % (label.replace('_', ' '), ' | '.join(
            '%s %%' % figures.get('mapping_lifted_pct_%s_%s' % (label, e), '') for e in est)))
    return rows + ['', benchdoc.footer('bench_mapping_spread.py')]


if __name__ == '__main__':
    import benchdoc
    with benchdoc.recorded('mapping_spread', 'bench_mapping_spread.py', title='Lifting spread on fr1/desk',
                           layout=layout):
        main()
