"""Reads for the questions about the past (pymongo, no rospy): an object's stored arrays,
newest first, and the trash entries of removed objects.

Every read is bounded by an index: the arrays by windows of the ``message_id`` index
between the object's first and last message, newest first, until ``limit`` sightings
or ``max_arrays`` documents; the trash by ``deleted_at`` (changes since a time),
``object_id`` or ``label`` (one object's removals; the newest 200 of a label).
"""
import pymongo

from yolo_store.mapping.history_query import sightings_in
from yolo_store.storage.history import own_query

WINDOW = 200          # message ids per query
PROJECTION = {'message_id': 1, 'header.stamp': 1, 'msgs': 1, '_id': 0}


_INDEXED = set()


def ensure_trash_indexes(trash):
    """The trash's indexes, made once per collection and client."""
    key = (id(trash.database.client), trash.full_name)
    if key in _INDEXED:
        return
    trash.create_index([('object_id', pymongo.ASCENDING)])
    trash.create_index([('label', pymongo.ASCENDING), ('deleted_at', pymongo.DESCENDING)])
    trash.create_index([('deleted_at', pymongo.ASCENDING)])
    _INDEXED.add(key)


def recent_sightings(history, label, position, size, first_message_id, last_message_id, limit=50,
                     max_arrays=2000):
    """(sightings newest first, complete): the boxes of the stored arrays in the object's
    message span that fused into it (``history_query.sightings_in``), at most ``limit``,
    reading at most ``max_arrays`` documents; ``complete`` when the whole span was read."""
    history.ensure()
    out, read = [], 0
    hi = int(last_message_id)
    lo_end = int(first_message_id) - 1
    while hi > lo_end and len(out) < limit and read < max_arrays:
        lo = max(lo_end, hi - WINDOW)
        docs = list(history.collection.find(own_query({'message_id': {'$gt': lo, '$lte': hi}}), PROJECTION,
                                            sort=[('message_id', pymongo.DESCENDING)]))
        read += len(docs)
        out += sightings_in(docs, label, position, size)
        hi = lo
    complete = hi <= lo_end and len(out) <= limit
    return out[:limit], complete


def trash_since(trash, since_s):
    """Trash entries written at or after ``since_s`` (the ``deleted_at`` index)."""
    ensure_trash_indexes(trash)
    return list(trash.find({'deleted_at': {'$gte': float(since_s)}}))


def trash_of(trash, object_ids=(), label=None, limit=200):
    """Trash entries of these object ids, or the newest ``limit`` of this label."""
    ensure_trash_indexes(trash)
    if label is not None:
        return list(trash.find({'label': label}).sort('deleted_at', pymongo.DESCENDING).limit(int(limit)))
    return list(trash.find({'object_id': {'$in': [int(i) for i in object_ids]}}))
