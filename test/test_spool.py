"""The append-only spool: durable appends, ordered replay, torn tails, truncation."""
import datetime
import math
import os

import bson

from yolo_store.spool import Spool


def _doc(i):
    return {'_id': bson.ObjectId(), 'message_id': i, 'msgs': [{'x': float(i), 'label': {'name': 'cup.$%d' % i}}],
            '_meta': {'inserted_at': datetime.datetime(2024, 5, 1, 12, 0, i % 60)}}


def test_replay_returns_appended_documents_in_order_after_reopen(tmp_path):
    path = str(tmp_path / 'spool' / 'a.spool')
    docs = [_doc(i) for i in range(1, 51)]
    with Spool(path) as spool:
        for d in docs:
            spool.append(d)
    with Spool(path) as again:
        replayed = again.replay()
    assert [d['message_id'] for d in replayed] == list(range(1, 51))
    assert replayed == docs  # every field, the ObjectIds and datetimes included


def test_nan_survives_the_spool(tmp_path):
    with Spool(str(tmp_path / 'b.spool')) as spool:
        spool.append({'message_id': 1, 'v': float('nan')})
        assert math.isnan(spool.replay()[0]['v'])


def test_torn_tail_is_ignored_and_overwritten_by_the_next_append(tmp_path):
    path = str(tmp_path / 'c.spool')
    with Spool(path) as spool:
        spool.append(_doc(1))
        spool.append(_doc(2))
    full = os.path.getsize(path)
    with open(path, 'r+b') as f:  # a crash in the middle of writing record 2
        f.truncate(full - 7)
    with Spool(path) as spool:
        assert [d['message_id'] for d in spool.replay()] == [1]
        spool.append(_doc(3))
    with Spool(path) as spool:
        assert [d['message_id'] for d in spool.replay()] == [1, 3]


def test_damaged_record_stops_the_replay_there(tmp_path):
    path = str(tmp_path / 'd.spool')
    with Spool(path) as spool:
        for i in (1, 2, 3):
            spool.append(_doc(i))
    first_len = int.from_bytes(open(path, 'rb').read(4), 'little') + 8
    with open(path, 'r+b') as f:  # flip one byte inside record 2's payload
        f.seek(first_len + 12)
        b = f.read(1)
        f.seek(first_len + 12)
        f.write(bytes([b[0] ^ 0xFF]))
    with Spool(path) as spool:
        assert [d['message_id'] for d in spool.replay()] == [1]


def test_truncate_empties_the_file(tmp_path):
    path = str(tmp_path / 'e.spool')
    with Spool(path) as spool:
        spool.append(_doc(1))
        assert spool.size() > 0
        spool.truncate()
        assert spool.size() == 0
        assert spool.replay() == []
        spool.append(_doc(2))
    with Spool(path) as spool:
        assert [d['message_id'] for d in spool.replay()] == [2]
