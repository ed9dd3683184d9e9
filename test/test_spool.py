"""The append-only spool: durable appends, ordered replay, torn tails, truncation, and
one process at a time."""
import datetime
import math
import os
import signal
import subprocess
import sys

import bson
import pytest

from yolo_store.storage.spool import Spool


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


def test_a_spool_is_held_by_one_holder_and_a_second_one_is_refused_naming_it(tmp_path):
    path = str(tmp_path / 'f.spool')
    with Spool(path, owner='node /robot_a/database') as spool:
        spool.append(_doc(1))
        with pytest.raises(OSError) as refused:
            Spool(path, owner='node /robot_b/database', lock_wait_s=0.2)
        text = str(refused.value)
        assert 'spool %s is in use by pid %d, node /robot_a/database, since ' % (path, os.getpid()) in text
        assert 'give each database node its own ~spool_path' in text
        assert [d['message_id'] for d in spool.replay()] == [1]  # the refused one touched nothing
    with Spool(path, owner='node /robot_b/database') as spool:  # free once the holder lets go
        assert [d['message_id'] for d in spool.replay()] == [1]


def test_a_killed_holder_lets_go_of_the_spool(tmp_path):
    path = str(tmp_path / 'g.spool')
    holder = subprocess.Popen(
        [sys.executable, '-c', 'import sys, time\nfrom yolo_store.storage.spool import Spool\n'
         's = Spool(sys.argv[1], owner="node /holder")\ns.append({"message_id": 7})\n'
         'print("held", flush=True)\ntime.sleep(60)\n', path], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == 'held'
        with pytest.raises(OSError, match='in use by pid %d, node /holder' % holder.pid):
            Spool(path)
        holder.send_signal(signal.SIGKILL)
        holder.wait(10)
        with Spool(path, lock_wait_s=5.0) as spool:
            assert [d['message_id'] for d in spool.replay()] == [7]
    finally:
        holder.kill()
        holder.wait()
