"""Questions to the object map: by label, within a radius, k nearest, relative (no rospy).

Works on any list of map objects: dicts (the ``objects`` collection's documents,
``position``/``size`` as ``{'x','y','z'}`` or sequences) or objects with
attributes (``fusion.FusedObject``, ``MapObject`` messages).  Fields read: ``id``
(or ``object_id``), ``label``, ``position``, ``size``, and when present ``shape``,
``weight``, ``belief``, ``removed``.  Results are the given objects themselves, with
their distances, so the caller converts them to its own reply type.

Labels are compared through ``labels.canonical_label`` (the one alias table:
COCO spellings such as "dining table", "tv", "couch" are the darknet "diningtable",
"tvmonitor", "sofa"), case-insensitively, with spaces, "_" and "-" ignored; a word
that is no label is looked up in ``labels.USER_SYNONYMS`` ("mug" is a cup), and an
unknown one is answered with the closest known labels.
"""
import math
from dataclasses import dataclass, field

import numpy as np

from yolo_store.detection.labels import canonical_label, suggestions, user_label

MODES = ('label', 'radius', 'nearest', 'relative')


class QueryError(ValueError):
    """A query that cannot be answered as asked; the text says what was wrong."""


@dataclass
class QueryResult:
    objects: list = field(default_factory=list)     # the matching map objects, best first
    distances: list = field(default_factory=list)   # m to the point / reference; 0 for label
    message: str = ''


def label_key(name):
    """Comparison key of a label: canonical spelling, lower case, no spaces/_/-."""
    text = ' '.join(str(name).replace('_', ' ').replace('-', ' ').split())
    return canonical_label(text).lower().replace(' ', '')


def attribute(obj, name, default=None):
    """Field ``name`` of a map object given as a dict (document) or an object."""
    if isinstance(obj, dict):
        return obj.get(name, default)
    return getattr(obj, name, default)


def object_id(obj):
    value = attribute(obj, 'id')
    if value is None:
        value = attribute(obj, 'object_id')
    return None if value is None else int(value)


def vec3(value, what):
    """A 3-vector of float64 from a sequence, a dict with x, y, z or a Point/Vector3."""
    if value is None:
        raise QueryError('map object has no %s' % what)
    if isinstance(value, dict):
        value = (value.get('x'), value.get('y'), value.get('z'))
    elif hasattr(value, 'x') and not isinstance(value, (list, tuple, np.ndarray)):
        value = (value.x, value.y, value.z)
    return np.asarray(value, dtype=np.float64).reshape(3)


def position_of(obj):
    return vec3(attribute(obj, 'position'), 'position')


def parse_point(point):
    """A finite 3D point from a sequence, a dict or a geometry_msgs/Point."""
    try:
        p = vec3(point, 'point')
    except (TypeError, ValueError) as e:
        raise QueryError('point must be three numbers x y z, got %r (%s)' % (point, e))
    if not np.isfinite(p).all():
        raise QueryError('point must be finite, got (%s)' % ', '.join('%g' % v for v in p))
    return p


def _live(objects, include_removed):
    return [o for o in objects if include_removed or not attribute(o, 'removed', False)]


def _check_label(objects, label, known_labels, what='label'):
    """Key of the label that the map or the detector knows for a typed word (itself, an
    alias or a user synonym: ``labels.user_label``); QueryError otherwise, with the
    closest known labels."""
    if not str(label).strip():
        raise QueryError('%s is empty' % what)
    in_map = sorted({str(attribute(o, 'label', '')) for o in objects})
    known = in_map + [str(n) for n in known_labels]
    found = user_label(label, known)
    if found is None:
        close = suggestions(label, known)
        raise QueryError('unknown %s %r: no object in the map has it and the detector does not '
                         'know it%s (labels in the map: %s)'
                         % (what, label, '; did you mean: %s' % ', '.join(close) if close else '',
                            ', '.join(in_map) if in_map else 'none, the map is empty'))
    return label_key(found)


def _check_k(k, need):
    try:
        k_int = int(k)
    except (TypeError, ValueError):
        raise QueryError('k must be a whole number, got %r' % (k,))
    if k_int != k or k_int < 0:
        raise QueryError('k must be a whole number >= %d, got %r' % (int(need), k))
    if need and k_int == 0:
        raise QueryError('k must be at least 1 (how many objects to return), got 0')
    return k_int


def _check_radius(radius):
    try:
        r = float(radius)
    except (TypeError, ValueError):
        raise QueryError('radius must be a number of metres, got %r' % (radius,))
    if not math.isfinite(r) or r < 0:
        raise QueryError('radius must be finite and >= 0 m, got %r' % (radius,))
    return r


def _with_label(objects, key):
    return [o for o in objects if key is None or label_key(attribute(o, 'label', '')) == key]


def _sorted_by_distance(objects, dists, limit):
    order = sorted(range(len(objects)), key=lambda i: (dists[i], object_id(objects[i]) or 0))
    if limit:
        order = order[:limit]
    return [objects[i] for i in order], [float(dists[i]) for i in order]


def _distances(objects, point):
    if not objects:
        return np.zeros(0)
    pos = np.array([position_of(o) for o in objects])
    return np.linalg.norm(pos - point, axis=1)


def by_label(objects, label, known_labels=(), include_removed=False, k=0):
    """Objects with this label (exact or alias), by id; ``k`` > 0 keeps the first k."""
    objs = _live(objects, include_removed)
    key = _check_label(objs, label, known_labels)
    k = _check_k(k, 0)
    found = sorted(_with_label(objs, key), key=lambda o: object_id(o) or 0)[:k or None]
    return QueryResult(found, [0.0] * len(found),
                       '%d object(s) labelled %s' % (len(found), label))


def within_radius(objects, point, radius, label='', known_labels=(), include_removed=False, k=0):
    """Objects whose centre is within ``radius`` m of ``point``, nearest first."""
    p, r = parse_point(point), _check_radius(radius)
    objs = _live(objects, include_removed)
    key = _check_label(objs, label, known_labels) if label else None
    k = _check_k(k, 0)
    objs = _with_label(objs, key)
    d = _distances(objs, p)
    inside = [i for i in range(len(objs)) if d[i] <= r]
    found, dist = _sorted_by_distance([objs[i] for i in inside], [d[i] for i in inside], k)
    return QueryResult(found, dist, '%d object(s)%s within %g m of (%g, %g, %g)'
                       % (len(found), ' labelled %s' % label if label else '', r, *p))


def nearest(objects, point, k=1, label='', known_labels=(), include_removed=False):
    """The ``k`` objects nearest to ``point`` (optionally only this label)."""
    p, k = parse_point(point), _check_k(k, 1)
    objs = _live(objects, include_removed)
    key = _check_label(objs, label, known_labels) if label else None
    objs = _with_label(objs, key)
    found, dist = _sorted_by_distance(objs, list(_distances(objs, p)), k)
    return QueryResult(found, dist, '%d nearest object(s)%s to (%g, %g, %g)'
                       % (len(found), ' labelled %s' % label if label else '', *p))


def nearest_to(objects, label, reference_label, k=1, known_labels=(), include_removed=False):
    """Objects with ``label``, nearest first to their closest ``reference_label`` object.

    "the cup nearest to the bottle": every cup's distance is that to its closest
    bottle (an object is never its own reference).
    """
    k = _check_k(k, 1)
    objs = _live(objects, include_removed)
    key = _check_label(objs, label, known_labels)
    ref_key = _check_label(objs, reference_label, known_labels, 'reference label')
    candidates, refs = _with_label(objs, key), _with_label(objs, ref_key)
    if not refs:
        return QueryResult([], [], 'no %s in the map to measure from' % reference_label)
    ref_pos = np.array([position_of(o) for o in refs])
    ref_ids = [object_id(o) for o in refs]
    kept, dists = [], []
    for c in candidates:
        d = np.linalg.norm(ref_pos - position_of(c), axis=1)
        own = [j for j, rid in enumerate(ref_ids) if rid is not None and rid == object_id(c)]
        d[own] = np.inf
        if np.isfinite(d).any():
            kept.append(c)
            dists.append(float(d.min()))
    found, dist = _sorted_by_distance(kept, dists, k)
    return QueryResult(found, dist, '%d %s nearest to a %s' % (len(found), label, reference_label))


def run_query(objects, mode, label='', point=None, radius=0.0, k=0, reference_label='',
              known_labels=(), include_removed=False):
    """One query in the terms of ``srv/QueryObjects.srv`` (mode label/radius/nearest/relative)."""
    mode = str(mode).strip().lower()
    if mode == 'label':
        return by_label(objects, label, known_labels, include_removed, k)
    if mode == 'radius':
        return within_radius(objects, point, radius, label, known_labels, include_removed, k)
    if mode == 'nearest':
        return nearest(objects, point, k, label, known_labels, include_removed)
    if mode == 'relative':
        return nearest_to(objects, label, reference_label, k, known_labels, include_removed)
    raise QueryError('unknown query mode %r (modes: %s)' % (mode, ', '.join(MODES)))


def find_by_id(objects, wanted, include_removed=False):
    """The object with this id; QueryError naming the ids there are otherwise."""
    objs = _live(objects, include_removed)
    for o in objs:
        if object_id(o) == int(wanted):
            return o
    ids = sorted(object_id(o) for o in objs)
    shown = ', '.join(str(i) for i in ids[:20]) + (' ...' if len(ids) > 20 else '')
    raise QueryError('no object with id %d in the map (ids: %s)' % (int(wanted), shown or 'none'))
