"""Compare an object map with ground truth (no rospy).

Ground truth (and maps exported as files) is a list of ``label, x, y, z`` with
optional extents ``lx, ly, lz``, in the map frame, metres, as

- CSV: a header line naming the columns (``label,x,y,z[,lx,ly,lz]``, any order,
  more columns ignored), ``#`` comment lines allowed; or
- YAML: a list of mappings with those keys, or a mapping with such a list under
  ``objects``.

Matching is class-aware and one-to-one: among map objects and ground-truth
objects of the same label, the assignment with the most pairs closer than the
threshold (centre distance) and then the smallest total distance
(Hungarian algorithm). Reported per threshold: precision, recall, F1, median
and max centre error of the matched pairs, and duplicates — unmatched map
objects of the same label within ``duplicate_radius`` of a matched map object
(one real object mapped twice).
"""
import csv
import math
import os
from dataclasses import dataclass, field

import numpy as np

THRESHOLDS = (0.25, 0.5)
DUPLICATE_RADIUS = 0.5
_UNMATCHABLE = 1e9


class EvaluationError(ValueError):
    """A ground-truth or map file that cannot be used; the text says what is wrong."""


@dataclass
class MapEntry:
    label: str
    x: float
    y: float
    z: float
    lx: float = float('nan')
    ly: float = float('nan')
    lz: float = float('nan')
    extra: dict = field(default_factory=dict)

    @property
    def position(self):
        return np.array([self.x, self.y, self.z], float)


def _entry(row, where):
    try:
        label = str(row['label']).strip()
    except KeyError:
        raise EvaluationError('%s: no "label"' % where)
    if not label:
        raise EvaluationError('%s: empty label' % where)
    values = {}
    for key in ('x', 'y', 'z', 'lx', 'ly', 'lz'):
        v = row.get(key)
        if v is None or (isinstance(v, str) and not v.strip()):
            if key in ('x', 'y', 'z'):
                raise EvaluationError('%s: no "%s" for %s' % (where, key, label))
            values[key] = float('nan')
            continue
        try:
            values[key] = float(v)
        except (TypeError, ValueError):
            raise EvaluationError('%s: "%s" of %s is not a number: %r' % (where, key, label, v))
        if key in ('x', 'y', 'z') and not math.isfinite(values[key]):
            raise EvaluationError('%s: "%s" of %s is not finite' % (where, key, label))
    extra = {k: v for k, v in row.items() if k not in ('label', 'x', 'y', 'z', 'lx', 'ly', 'lz')}
    return MapEntry(label, extra=extra, **values)


def load_entries(path):
    """MapEntry list of a CSV or YAML file in the format above (EvaluationError if bad)."""
    if not os.path.exists(path):
        raise EvaluationError('%s does not exist' % path)
    ext = os.path.splitext(path)[1].lower()
    if ext in ('.yaml', '.yml'):
        import yaml
        with open(path) as f:
            try:
                doc = yaml.safe_load(f)
            except yaml.YAMLError as e:
                raise EvaluationError('%s is not valid YAML: %s' % (path, e))
        if isinstance(doc, dict):
            doc = doc.get('objects')
        if not isinstance(doc, list):
            raise EvaluationError('%s: expected a list of objects (or "objects:" with a list)' % path)
        rows = doc
    else:
        with open(path, newline='') as f:
            lines = [line for line in f if line.strip() and not line.lstrip().startswith('#')]
        reader = csv.DictReader(lines, skipinitialspace=True)
        if reader.fieldnames is None or 'label' not in [c.strip() for c in reader.fieldnames]:
            raise EvaluationError('%s: the first line must be a header naming the columns '
                                  'label,x,y,z[,lx,ly,lz]' % path)
        rows = [{(k or '').strip(): v for k, v in r.items()} for r in reader]
    entries = []
    for i, row in enumerate(rows):
        if not isinstance(row, dict):
            raise EvaluationError('%s: object %d is not a mapping' % (path, i + 1))
        entries.append(_entry(row, '%s object %d' % (path, i + 1)))
    return entries


def save_entries(path, entries, extra_columns=()):
    """Write entries as CSV (label,x,y,z,lx,ly,lz + extra columns from ``entry.extra``)."""
    cols = ['label', 'x', 'y', 'z', 'lx', 'ly', 'lz'] + list(extra_columns)
    with open(path, 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(cols)
        for e in entries:
            row = [e.label] + ['%.4f' % getattr(e, k) for k in ('x', 'y', 'z', 'lx', 'ly', 'lz')]
            row += [e.extra.get(c, '') for c in extra_columns]
            w.writerow(row)


def match(objects, truth, threshold):
    """One-to-one class-aware matching; list of (object index, truth index, distance)."""
    from scipy.optimize import linear_sum_assignment
    pairs = []
    for label in sorted({o.label for o in objects} & {t.label for t in truth}):
        oi = [i for i, o in enumerate(objects) if o.label == label]
        ti = [j for j, t in enumerate(truth) if t.label == label]
        op = np.array([objects[i].position for i in oi])
        tp = np.array([truth[j].position for j in ti])
        dist = np.linalg.norm(op[:, None, :] - tp[None, :, :], axis=2)
        # Pairs beyond the threshold are forbidden; their huge cost makes the assignment
        # take as many allowed pairs as possible, then the smallest total distance.
        cost = np.where(dist <= threshold, dist, _UNMATCHABLE)
        rows, cols = linear_sum_assignment(cost)
        for r, c in zip(rows, cols):
            if dist[r, c] <= threshold:
                pairs.append((oi[r], ti[c], float(dist[r, c])))
    pairs.sort()
    return pairs


@dataclass
class Score:
    threshold: float
    n_map: int
    n_truth: int
    matched: int
    precision: float
    recall: float
    f1: float
    median_error: float
    max_error: float
    duplicates: int
    pairs: list
    missed: list          # truth indices without a match
    false_positives: list  # map indices without a match (duplicates included)
    duplicate_indices: list


def evaluate(objects, truth, thresholds=THRESHOLDS, duplicate_radius=DUPLICATE_RADIUS):
    """A Score per threshold (in the order given)."""
    scores = []
    for th in thresholds:
        pairs = match(objects, truth, th)
        m = len(pairs)
        precision = m / len(objects) if objects else 0.0
        recall = m / len(truth) if truth else 0.0
        f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
        errors = [d for _, _, d in pairs]
        matched_obj = {i for i, _, _ in pairs}
        matched_truth = {j for _, j, _ in pairs}
        unmatched = [i for i in range(len(objects)) if i not in matched_obj]
        duplicates = []
        for i in unmatched:
            near = [k for k in matched_obj if objects[k].label == objects[i].label
                    and np.linalg.norm(objects[k].position - objects[i].position) <= duplicate_radius]
            if near:
                duplicates.append(i)
        scores.append(Score(th, len(objects), len(truth), m, precision, recall, f1,
                            float(np.median(errors)) if errors else float('nan'),
                            float(np.max(errors)) if errors else float('nan'),
                            len(duplicates), pairs,
                            [j for j in range(len(truth)) if j not in matched_truth],
                            unmatched, duplicates))
    return scores


def format_scores(scores, objects=None, truth=None):
    """Text report: one summary line per threshold, then the matches of the last threshold."""
    lines = ['%-10s %5s %5s %7s %9s %7s %6s %10s %9s %10s' % (
        'threshold', 'map', 'truth', 'matched', 'precision', 'recall', 'F1', 'median[m]', 'max[m]', 'duplicates')]
    for s in scores:
        lines.append('%-10s %5d %5d %7d %9.3f %7.3f %6.3f %10s %9s %10d' % (
            '%.2f m' % s.threshold, s.n_map, s.n_truth, s.matched, s.precision, s.recall, s.f1,
            '%.3f' % s.median_error if s.pairs else '-', '%.3f' % s.max_error if s.pairs else '-',
            s.duplicates))
    if objects is not None and truth is not None and scores:
        s = scores[-1]
        lines.append('')
        lines.append('matches within %.2f m:' % s.threshold)
        for i, j, d in s.pairs:
            lines.append('  %-14s map (%6.2f %6.2f %6.2f)  truth (%6.2f %6.2f %6.2f)  %.3f m' % (
                truth[j].label, objects[i].x, objects[i].y, objects[i].z, truth[j].x, truth[j].y, truth[j].z, d))
        for j in s.missed:
            lines.append('  missed        %-14s (%6.2f %6.2f %6.2f)' % (truth[j].label, truth[j].x, truth[j].y, truth[j].z))
        dup = set(s.duplicate_indices)
        for i in s.false_positives:
            lines.append('  %-13s %-14s (%6.2f %6.2f %6.2f)' % (
                'duplicate' if i in dup else 'extra', objects[i].label, objects[i].x, objects[i].y, objects[i].z))
    return '\n'.join(lines)


def scores_dict(scores):
    """Plain-data summary (for JSON output)."""
    return [dict(threshold=s.threshold, n_map=s.n_map, n_truth=s.n_truth, matched=s.matched,
                 precision=s.precision, recall=s.recall, f1=s.f1,
                 median_error=None if not s.pairs else s.median_error,
                 max_error=None if not s.pairs else s.max_error, duplicates=s.duplicates)
            for s in scores]


def entries_from_documents(docs):
    """MapEntry list of the fused-object documents of the ``objects`` collection that the map
    shows: unconfirmed objects (``confirmed: false``; documents without the field count as
    confirmed) and removed ones are left out."""
    entries = []
    for doc in docs:
        if doc.get('confirmed', True) is False or doc.get('removed') or doc.get('kind', 'object') != 'object':
            continue
        try:
            p, s = doc['position'], doc['size']
            entries.append(MapEntry(str(doc['label']), float(p['x']), float(p['y']), float(p['z']),
                                    float(s['x']), float(s['y']), float(s['z']),
                                    extra=dict(id=doc.get('object_id', doc.get('_id')), shape=doc.get('shape', ''),
                                               weight=doc.get('weight', ''), times_seen=doc.get('times_seen', ''))))
        except (KeyError, TypeError, ValueError) as e:
            raise EvaluationError('object document %r has no usable label/position/size: %s'
                                  % (doc.get('_id'), e))
    return entries


def load_map_from_database(uri, database='message_store', collection='objects'):
    """MapEntry list of the fused objects stored by the map node."""
    from yolo_store.storage.object_store import ObjectStore
    store = ObjectStore(uri, database, collection)
    try:
        _, docs = store.load()
    finally:
        store.close()
    return entries_from_documents(docs)
