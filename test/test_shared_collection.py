"""The shared ``message_store`` collection: yolo_store's history next to documents other
programs write there the way mongodb_store does (its MessageStoreProxy → message_store_node
→ util.store_message), on a real MongoDB-protocol server.

``proxy_document`` rebuilds such a document with pymongo alone, following
mongodb_store/scripts/message_store_node.py (``insert_ros_srv``: ``inserted_at`` from
``rospy.get_rostime()``, ``inserted_by`` the caller id, ``published_at``/``timestamp`` from
``header.stamp``) and mongodb_store/src/mongodb_store/util.py (``store_message``: the
message's slots at the top level via ``msg_to_document``, plus ``stored_class`` and
``stored_type``; the ``_id`` left to the driver).  Nothing of mongodb_store is imported.
"""
import datetime
import logging
import threading

import genpy
import pymongo
import pymongo.collection
import pymongo.errors
import pytest

from yolo_store.mapping.fusion import FusionConfig
from yolo_store.mapping.object_map import ObjectMap
from yolo_store.msg import StageTiming, pom_Array, pom_msg
from yolo_store.storage import history as history_lib
from yolo_store.storage.history import ArrayHistory, to_document
from yolo_store.storage.object_store import ObjectStore


def _plain(value):
    # util.sanitize_value: messages and times as sub-documents, lists item by item.
    if isinstance(value, genpy.Message):
        return {slot: _plain(getattr(value, slot)) for slot in value.__slots__}
    if isinstance(value, (genpy.Time, genpy.Duration)):
        return {'secs': value.secs, 'nsecs': value.nsecs}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def proxy_document(msg, callerid='/other_node', rostime=1700000100.0):
    doc = _plain(msg)
    stamp = msg.header.stamp if hasattr(msg, 'header') else genpy.Time.from_sec(rostime)
    doc['_meta'] = {'inserted_at': datetime.datetime.utcfromtimestamp(rostime), 'inserted_by': callerid,
                    'published_at': datetime.datetime.utcfromtimestamp(stamp.to_sec()),
                    'timestamp': stamp.to_nsec(),
                    'stored_class': msg.__module__ + '.' + type(msg).__name__, 'stored_type': msg._type}
    return doc


def cups(seq, message_id=0, x=0.5):
    a = pom_Array()
    a.header.seq = seq
    a.header.stamp = genpy.Time(1700000000 + seq, 0)
    a.header.frame_id = 'map'
    a.message_id = message_id
    m = pom_msg()
    m.header = a.header
    m.label.name, m.label.confidence = 'cup', 0.8
    m.x, m.y, m.z = x, 0.5, 0.8
    m.lx, m.ly, m.lz = 0.08, 0.08, 0.1
    a.msgs.append(m)
    return a


def timing(message_id):
    t = StageTiming(node='/other', message_id=message_id, stages=['a'], ms=[1.0])
    t.header.stamp = genpy.Time(1700000050, 0)
    return t


def foreign_writes(raw):
    """What other writers put into the collection; every insert must succeed."""
    raw.insert_one(proxy_document(cups(90, message_id=0, x=3.0)))
    raw.insert_one(proxy_document(cups(91, message_id=0, x=3.0)))    # a second one with message_id 0
    raw.insert_one(proxy_document(cups(92, message_id=2, x=3.0)))    # an id yolo_store has given
    raw.insert_one(proxy_document(timing(1)))                         # another type with a message_id
    raw.insert_one(proxy_document(timing(1)))


def test_foreign_writers_and_yolo_store_share_the_collection(mongo_server):
    history = ArrayHistory(mongo_server.uri)
    raw = pymongo.MongoClient(mongo_server.uri).message_store.message_store
    try:
        assert [history.insert(cups(s)) for s in (1, 2)] == [1, 2]
        foreign_writes(raw)
        assert history.insert(cups(3)) == 3
        foreign_writes(raw)                         # again, after yolo_store wrote meanwhile
        assert history.max_index() == 3
        assert [d['message_id'] for d in history.iter_all()] == [1, 2, 3]
        assert all(d['_meta']['inserted_by'] != '/other_node' for d in history.iter_since(0))
        assert history.find_by_id(2)['header']['seq'] == 2

        # A second program (a restarted node) sees the same history.
        again = ArrayHistory(mongo_server.uri)
        assert again.max_index() == 3 and again.insert(cups(4)) == 4
        again.close()

        # The map's reads: only yolo_store's four arrays are fused.
        objects = ObjectStore(mongo_server.uri)
        m = ObjectMap(FusionConfig(min_times_seen=1), ArrayHistory(mongo_server.uri), objects)
        assert m.restore(threading.Event())
        m.update_once()
        assert m.fused.last_message_id == 4 and m.fused.arrays_fused == 4
        assert [o.times_seen for o in m.fused.objects()] == [4]       # the cup at x 3.0 is foreign
        m.history.close()
        objects.close()

        # mongodb_store's query by type still finds everything of that type.
        assert raw.count_documents({'_meta.stored_type': 'yolo_store/pom_Array'}) == 4 + 6
        assert raw.count_documents({'_meta.stored_type': 'yolo_store/StageTiming'}) == 4
    finally:
        history.close()
        raw.database.client.close()


def test_a_collection_of_the_previous_version_is_migrated(mongo_server, caplog):
    """The previous version: a unique (sparse) index on message_id over every document,
    documents without the yolo_store marker, and a counter."""
    client = pymongo.MongoClient(mongo_server.uri)
    raw = client.message_store.message_store
    raw.create_index([('message_id', pymongo.ASCENDING)], name='message_id_unique', unique=True, sparse=True)
    for i in (1, 2, 3):
        doc = to_document(cups(i), message_id=i)
        del doc['_meta']['yolo_store_history']
        raw.insert_one(doc)
    raw.insert_one(proxy_document(cups(90, message_id=0, x=3.0)))      # the one id 0 the old index let in
    client.message_store.yolo_store_counters.insert_one({'_id': 'message_store.message_store.message_id',
                                                         'max_index': 3})
    history = ArrayHistory(mongo_server.uri)
    try:
        with caplog.at_level(logging.WARNING, logger='yolo_store.storage.history'):
            assert history.max_index() == 3
        assert 'marked 3 pom_Array documents' in caplog.text
        indexes = raw.index_information()
        assert 'message_id_unique' not in indexes
        assert indexes['message_id_yolo_store_unique']['unique']
        assert indexes['message_id_yolo_store_unique']['partialFilterExpression']
        assert [d['message_id'] for d in history.iter_all()] == [1, 2, 3]
        foreign_writes(raw)
        assert history.insert(cups(4)) == 4
        assert [d['message_id'] for d in history.iter_all()] == [1, 2, 3, 4]
        with pytest.raises(pymongo.errors.DuplicateKeyError):   # yolo_store's ids stay unique
            history.insert(cups(5), message_id=4, reassign=False)
    finally:
        history.close()
        client.close()


def test_a_server_with_one_index_per_key_pattern_is_migrated_too(mongo_server, monkeypatch):
    """mongod before 5.0 refuses a second index on {message_id: 1} with other options
    (IndexOptionsConflict, 85): the previous index is dropped first."""
    client = pymongo.MongoClient(mongo_server.uri)
    raw = client.message_store.message_store
    raw.create_index([('message_id', pymongo.ASCENDING)], name='message_id_unique', unique=True, sparse=True)
    doc = to_document(cups(1), message_id=1)
    del doc['_meta']['yolo_store_history']
    raw.insert_one(doc)
    original = pymongo.collection.Collection.create_index

    def create_index(self, keys, **kwargs):
        if 'message_id_unique' in self.index_information() and kwargs.get('name') != 'message_id_unique':
            raise pymongo.errors.OperationFailure('Index with name: x already exists with different options', 85)
        return original(self, keys, **kwargs)

    monkeypatch.setattr(pymongo.collection.Collection, 'create_index', create_index)
    history = ArrayHistory(mongo_server.uri)
    try:
        assert history.max_index() == 1
        indexes = raw.index_information()
        assert 'message_id_unique' not in indexes and indexes['message_id_yolo_store_unique']['unique']
        foreign_writes(raw)
        assert history.insert(cups(2)) == 2
    finally:
        history.close()
        client.close()


@pytest.mark.parametrize('server_does', ['refuse', 'ignore'])
def test_without_partial_indexes_a_plain_index_and_a_warning(mongo_server, monkeypatch, caplog, server_does):
    original = pymongo.collection.Collection.create_index

    def create_index(self, keys, **kwargs):
        if 'partialFilterExpression' in kwargs:
            if server_does == 'refuse':
                raise pymongo.errors.OperationFailure('unknown index option partialFilterExpression', 67)
            kwargs.pop('partialFilterExpression')   # a server that drops what it does not know
        return original(self, keys, **kwargs)

    monkeypatch.setattr(pymongo.collection.Collection, 'create_index', create_index)
    history = ArrayHistory(mongo_server.uri)
    raw = pymongo.MongoClient(mongo_server.uri).message_store.message_store
    try:
        with caplog.at_level(logging.WARNING, logger='yolo_store.storage.history'):
            assert history.insert(cups(1)) == 1
        assert 'could not create the partial unique index' in caplog.text
        indexes = raw.index_information()
        assert history_lib.MESSAGE_ID_INDEX not in indexes and not indexes['message_id_1'].get('unique')
        foreign_writes(raw)
        assert [history.insert(cups(s)) for s in (2, 3)] == [2, 3]
        assert [d['message_id'] for d in history.iter_all()] == [1, 2, 3]
    finally:
        history.close()
        raw.database.client.close()


# ---------------------------------------------------------------- the objects collection

def mongodb_store_decode(entry):
    """A stored document → ROS message the way message_store_node's query_messages_ros_srv
    does it: the class named by ``_meta.stored_class`` (util.load_class), filled by
    util.fill_message (every slot present in the document: sub-documents into the nested
    message or time, lists of messages item by item, anything else set as it is), then
    serialised for the reply (util.serialise_message) and read back by the proxy."""
    import importlib
    import io
    module, _, name = entry['_meta']['stored_class'].rpartition('.')
    cls = getattr(importlib.import_module(module), name)

    def fill(message, document):
        for slot, slot_type in zip(message.__slots__, getattr(message, '_slot_types', [''] * len(message.__slots__))):
            if slot not in document:
                continue
            value = document[slot]
            if isinstance(value, dict):
                fill(getattr(message, slot), value)
            elif isinstance(value, list) and '/' in slot_type:
                item_cls = genpy.message.get_message_class(slot_type[:-2])
                items = []
                for v in value:
                    items.append(item_cls())
                    fill(items[-1], v)
                setattr(message, slot, items)
            else:
                setattr(message, slot, value)

    message = cls()
    fill(message, entry)
    buf = io.BytesIO()
    message.serialize(buf)
    return cls().deserialize(buf.getvalue())


def fused_map(uri, objects=None, arrays=4):
    history = ArrayHistory(uri)
    for s in range(1, arrays + 1):
        history.insert(cups(s))
        history.insert(cups(s, x=2.0))
    history.close()
    m = ObjectMap(FusionConfig(min_times_seen=1), ArrayHistory(uri), objects or ObjectStore(uri))
    assert m.restore(threading.Event())
    m.update_once()
    return m


def test_object_documents_decode_as_map_objects_the_mongodb_store_way(mongo_server):
    from yolo_store.msg import MapObject
    objects = ObjectStore(mongo_server.uri, clock=lambda: 2000.25, inserted_by='/object_map')
    m = fused_map(mongo_server.uri, objects)
    raw = pymongo.MongoClient(mongo_server.uri).message_store.objects
    try:
        entries = list(raw.find({'_meta.stored_type': 'yolo_store/MapObject'}).sort('_id'))
        assert len(entries) == 2 and raw.count_documents({}) == 3     # and the state document
        assert raw.find_one({'_id': 'map_state'}).get('_meta') is None
        for entry, obj in zip(entries, sorted(m.fused.objects(), key=lambda o: o.id)):
            msg = mongodb_store_decode(entry)
            assert isinstance(msg, MapObject)
            assert (msg.id, msg.label, msg.shape, msg.times_seen, msg.removed) == (obj.id, 'cup', m.fused.shape_of(obj), 4, False)
            assert (msg.position.x, msg.position.y, msg.position.z) == pytest.approx(obj.position)
            assert (msg.size.x, msg.size.y, msg.size.z) == pytest.approx(obj.size)
            assert msg.label_share == pytest.approx(obj.label_share) and msg.weight == pytest.approx(obj.weight)
            assert msg.first_seen == genpy.Time(1700000001, 0) and msg.last_seen == genpy.Time(1700000004, 0)
            assert 0 < msg.belief <= 1
            meta = entry['_meta']
            assert meta['stored_class'] == 'yolo_store.msg._MapObject.MapObject'
            assert meta['inserted_by'] == '/object_map'
            assert meta['inserted_at'] == datetime.datetime(1970, 1, 1, 0, 33, 20, 250000)
            assert entry['votes'] and 'seen_with' in entry        # yolo_store's own fields stay
        # An object that left the map on evidence decodes with removed set.
        doc = dict(m.fused.object_document(entries[0]['_id']), belief=0.05)
        objects.mark_removed(doc, removed_at=5.0, belief=0.05, through_message_id=4)
        gone = mongodb_store_decode(raw.find_one({'_id': entries[0]['_id']}))
        assert gone.removed and gone.belief == pytest.approx(0.05)
    finally:
        m.history.close()
        objects.close()
        raw.database.client.close()


def test_a_map_saved_by_the_previous_version_is_restored_and_its_trash_moved(mongo_server):
    m = fused_map(mongo_server.uri)
    m.history.close()
    m.object_store.close()
    client = pymongo.MongoClient(mongo_server.uri)
    db = client.message_store
    try:
        # What the previous version wrote: no _meta and MapObject fields, trash in objects_trash.
        db.objects.update_many({'kind': 'object'}, {'$unset': {'_meta': 1, 'id': 1, 'first_seen': 1,
                                                               'last_seen': 1, 'removed': 1}})
        db.objects_trash.insert_one({'_id': '9@1.000000', 'object_id': 9, 'label': 'vase', 'reason': 'delete_object',
                                     'position': {'x': 5.0, 'y': 5.0, 'z': 0.5}, 'size': {'x': 0.1, 'y': 0.1, 'z': 0.2},
                                     'deleted_at': 1.0, 'through_message_id': 2})
        again = ObjectMap(FusionConfig(min_times_seen=1), ArrayHistory(mongo_server.uri), ObjectStore(mongo_server.uri))
        assert again.restore(threading.Event())
        assert again.ready and len(again.fused) == 2           # restored, not rebuilt
        entries = list(db.objects.find({'kind': 'object'}))
        assert [mongodb_store_decode(e).times_seen for e in entries] == [4, 4]
        again.update_once()
        assert 'objects_trash' not in db.list_collection_names()
        assert [d['object_id'] for d in db.objects_Trash.find()] == [9]
        again.history.close()
        again.object_store.close()
    finally:
        client.close()
