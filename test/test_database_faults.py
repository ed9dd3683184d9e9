"""Faults the database node must survive without losing an acknowledged array:
kill -9 of the server or of the node while a producer streams, a hung server (SIGSTOP),
two database nodes of one environment, two producers at once, and bad input.  Real
master, real server, real processes."""
import os
import signal
import threading
import time
import uuid
from collections import Counter

import genpy
import pytest

from helpers import wait_for
from yolo_store.msg import pom_Array, pom_msg
from yolo_store.srv import GetMaxIndex, StorePomArray
from yolo_store.storage.spool import Spool
from yolo_store.storage.history import ArrayHistory, to_document, to_message


def make_array(tag, seq, n=2, label='cup'):
    """An array whose header (frame_id = producer tag, seq = its number) identifies it."""
    a = pom_Array()
    a.header.seq = seq
    a.header.stamp = genpy.Time(1700001000 + seq, 0)
    a.header.frame_id = tag
    for i in range(n):
        m = pom_msg()
        m.element_id = i
        m.label.name = label
        m.label.confidence = 0.5
        m.x, m.y, m.z = float(seq), float(i), 0.5
        m.lx, m.ly, m.lz = 0.1, 0.1, 0.1
        a.msgs.append(m)
    return a


class Producer:
    """Streams arrays to ``<node>/store`` like the mapping node: ask GetMaxIndex + 1 (or
    let the node assign with id 0), wait for the answer, retry the same request when
    the node is away."""

    def __init__(self, rospy, node, tag, explicit_ids=True):
        self.rospy, self.node, self.tag, self.explicit_ids = rospy, node, tag, explicit_ids
        self.acked = {}  # seq -> message_id answered (0: spooled, no id given yet)
        self.retries = 0
        self._connect()

    def _connect(self):
        self.rospy.wait_for_service(self.node + '/store', 60)
        self.store = self.rospy.ServiceProxy(self.node + '/store', StorePomArray, persistent=True)
        self.get_max = self.rospy.ServiceProxy(self.node + '/get_max_index', GetMaxIndex, persistent=True)

    def run(self, count, first=0):
        for seq in range(first, first + count):
            array = make_array(self.tag, seq)
            while True:
                try:
                    if self.explicit_ids and array.message_id == 0:
                        array.message_id = self.get_max().max_index + 1
                    reply = self.store(array)
                    break
                except (self.rospy.ServiceException, self.rospy.ROSException, OSError):
                    self.retries += 1
                    time.sleep(0.05)
                    self._connect()
            assert reply.success, reply.message
            self.acked[seq] = reply.message_id


def check_exactly_once(db, producers):
    """Every acknowledged array is stored once, and an id given in an answer names it
    (0 = spooled, no id given)."""
    docs = list(db.iter_all())
    ids = [d['message_id'] for d in docs]
    assert len(ids) == len(set(ids))
    by_key = Counter((d['header']['frame_id'], d['header']['seq']) for d in docs)
    by_id = {d['message_id']: d for d in docs}
    acked = sum(len(p.acked) for p in producers)
    lost = ['%s/%d' % (p.tag, seq) for p in producers for seq in p.acked if by_key[(p.tag, seq)] == 0]
    assert not lost, '%d of %d acknowledged arrays lost: %s' % (len(lost), acked, ', '.join(lost[:10]))
    for p in producers:
        for seq, message_id in p.acked.items():
            assert by_key[(p.tag, seq)] == 1, 'array %s/%d stored %d times' % (p.tag, seq, by_key[(p.tag, seq)])
            if message_id == 0:
                continue
            doc = by_id.get(message_id)
            assert doc is not None, 'array %s/%d acknowledged as %d: no such id' % (p.tag, seq, message_id)
            assert (doc['header']['frame_id'], doc['header']['seq']) == (p.tag, seq), (
                'array %s/%d acknowledged as %d, which names %s/%d' % (
                    p.tag, seq, message_id, doc['header']['frame_id'], doc['header']['seq']))
            assert to_message(doc).msgs[0] == make_array(p.tag, seq).msgs[0]
    return docs


def learn_spooled_ids(db, producers):
    """Store every array acknowledged without an id again (a retry, now the server is
    back): the answer is the id it was stored under, and nothing is stored twice."""
    before = db.collection.count_documents({})
    for p in producers:
        p._connect()  # the node may have been restarted since
        for seq in [s for s, i in p.acked.items() if i == 0]:
            reply = p.store(make_array(p.tag, seq))
            assert reply.success and reply.message_id > 0, reply.message
            p.acked[seq] = reply.message_id
    assert db.collection.count_documents({}) == before, 'a retry stored a second copy'


def start_database(start_node, rospy_node, server, tmp_path, name):
    node = start_node('database_node', name=name,
                      params={'mongodb_uri': server.uri, 'spool_path': str(tmp_path / 'spool' / 'db.spool'),
                              'retry_initial_s': 0.1, 'retry_max_s': 0.5, 'server_timeout_s': 1.0})
    rospy_node.wait_for_service(name + '/store', 30)
    return node


def when(producer, count, action):
    def run():
        while len(producer.acked) < count:
            time.sleep(0.005)
        action()
    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def test_server_killed_while_streaming_loses_nothing(start_node, rospy_node, mongo_server, tmp_path):
    node = start_database(start_node, rospy_node, mongo_server, tmp_path, '/test_dbf_1')
    producer = Producer(rospy_node, '/test_dbf_1', 'server_kill')
    def outage():
        mongo_server.kill()
        while len(producer.acked) < 600:  # 300 arrays acknowledged from the spool only
            time.sleep(0.005)
        mongo_server.start()

    chaos = when(producer, 300, outage)
    producer.run(1000)
    chaos.join(60)
    assert mongo_server.running()
    given = [i for i in producer.acked.values() if i]
    assert len(given) == len(set(given)) and len(given) >= 300
    assert list(producer.acked.values()).count(0) >= 300  # spooled: acknowledged without an id
    db = ArrayHistory(mongo_server.uri)
    wait_for(lambda: db.max_index() == 1000 and not (tmp_path / 'spool' / 'db.spool').stat().st_size,
             60, what='the spooled arrays flushed to the restarted server')
    assert len(check_exactly_once(db, [producer])) == 1000
    learn_spooled_ids(db, [producer])
    assert sorted(producer.acked.values()) == list(range(1, 1001))
    check_exactly_once(db, [producer])
    log = node.log()
    assert log.count('unreachable') == 1, log[-3000:]  # once per outage, not per array
    assert 'is back after' in log
    assert node.running()
    db.close()


def test_node_killed_while_streaming_loses_nothing(start_node, rospy_node, mongo_server, tmp_path):
    node = start_database(start_node, rospy_node, mongo_server, tmp_path, '/test_dbf_2')
    producer = Producer(rospy_node, '/test_dbf_2', 'node_kill')

    def crash_and_restart():
        node.kill9()
        node.start()

    crasher = when(producer, 400, crash_and_restart)
    producer.run(1000)
    crasher.join(60)
    assert producer.retries >= 1  # the node really was away mid-stream
    db = ArrayHistory(mongo_server.uri)
    assert len(check_exactly_once(db, [producer])) == 1000
    assert db.max_index() == 1000
    db.close()


def test_node_killed_during_an_outage_replays_its_spool(start_node, rospy_node, mongo_server, tmp_path):
    node = start_database(start_node, rospy_node, mongo_server, tmp_path, '/test_dbf_3')
    producer = Producer(rospy_node, '/test_dbf_3', 'spool_replay')
    producer.run(20)
    mongo_server.kill()
    more = Producer(rospy_node, '/test_dbf_3', 'spool_replay_2')
    more.run(100)  # acknowledged from the spool only
    assert (tmp_path / 'spool' / 'db.spool').stat().st_size > 0
    node.kill9()
    node.start()  # the server is still down: ids continue from the spool
    after = Producer(rospy_node, '/test_dbf_3', 'spool_replay_3')
    after.run(30)
    assert sorted(producer.acked.values()) == list(range(1, 21))
    assert set(more.acked.values()) == set(after.acked.values()) == {0}  # spooled: no id given
    mongo_server.start()
    db = ArrayHistory(mongo_server.uri)
    wait_for(lambda: db.max_index() == 150, 60, what='the replayed spool flushed')
    assert len(check_exactly_once(db, [producer, more, after])) == 150
    learn_spooled_ids(db, [more, after])
    assert sorted(list(producer.acked.values()) + list(more.acked.values()) + list(after.acked.values())) \
        == list(range(1, 151))
    check_exactly_once(db, [producer, more, after])
    assert 'from the spool' in node.log()
    db.close()


def test_two_producers_at_once_get_unique_ids(start_node, rospy_node, mongo_server, tmp_path):
    start_database(start_node, rospy_node, mongo_server, tmp_path, '/test_dbf_4')
    # One asks GetMaxIndex + 1 (and so races the other), one lets the node assign.
    producers = [Producer(rospy_node, '/test_dbf_4', 'racer', explicit_ids=True),
                 Producer(rospy_node, '/test_dbf_4', 'assigned', explicit_ids=False)]
    threads = [threading.Thread(target=p.run, args=(200,)) for p in producers]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    ids = [i for p in producers for i in p.acked.values()]
    assert len(ids) == 400 and len(set(ids)) == 400
    db = ArrayHistory(mongo_server.uri)
    assert len(check_exactly_once(db, producers)) == 400
    assert db.max_index() == 400
    db.close()


def test_bad_input_is_stored_or_rejected_clearly_and_the_node_keeps_running(
        start_node, rospy_node, mongo_server, tmp_path):
    node = start_database(start_node, rospy_node, mongo_server, tmp_path, '/test_dbf_5')
    store = rospy_node.ServiceProxy('/test_dbf_5/store', StorePomArray)
    db = ArrayHistory(mongo_server.uri)

    nan = make_array('bad', 1, n=3)
    nan.msgs[1].y = float('nan')
    reply = store(nan)
    assert not reply.success and reply.message_id == 0
    assert 'element 1 (label "cup"): y is nan, not a finite number' in reply.message
    inf = make_array('bad', 2)
    inf.msgs[0].lx = float('inf')
    reply = store(inf)
    assert not reply.success and 'lx is inf' in reply.message

    empty = make_array('empty', 3, n=0)
    reply = store(empty)
    assert reply.success and reply.message_id == 1
    assert to_message(db.find_by_id(1)).msgs == []

    big = make_array('big', 4, n=10000)
    reply = store(big)
    assert reply.success and reply.message_id == 2
    big.message_id = 2
    assert to_message(db.find_by_id(2)) == big

    odd = make_array('labels', 5, n=3, label='$gt')
    odd.msgs[1].label.name = 'shelf.top'
    odd.msgs[2].label.name = 'a.$b.c'
    reply = store(odd)
    assert reply.success and reply.message_id == 3
    assert [m.label.name for m in to_message(db.find_by_id(3)).msgs] == ['$gt', 'shelf.top', 'a.$b.c']

    huge = make_array('huge', 6, n=1)
    huge.msgs[0].label.name = 'x' * (17 * 1024 * 1024)
    reply = store(huge)
    assert not reply.success and 'over the 16 MB limit' in reply.message

    # Fire-and-forget producers get a warning in the node's log instead of an answer.
    pub = rospy_node.Publisher('/test_dbf_5/pom_array', pom_Array, queue_size=10)
    wait_for(lambda: pub.get_num_connections() > 0, 10, what='database subscribing ~pom_array')
    pub.publish(nan)
    wait_for(lambda: node.log().count('y is nan') >= 2, 10, what='the topic array rejected in the log')
    pub.publish(make_array('good', 7))
    wait_for(lambda: db.max_index() == 4, 10, what='a good array stored after the bad ones')
    assert node.running()
    assert 'rejected pom_Array' in node.log()
    db.close()


def test_message_ids_beyond_int32_are_refused_and_nothing_is_stored(start_node, rospy_node, mongo_server, tmp_path):
    node = start_database(start_node, rospy_node, mongo_server, tmp_path, '/test_dbf_6')
    store = rospy_node.ServiceProxy('/test_dbf_6/store', StorePomArray)
    get_max = rospy_node.ServiceProxy('/test_dbf_6/get_max_index', GetMaxIndex)
    db = ArrayHistory(mongo_server.uri)
    # 2**31 - 1 fits the int32 field, but the next id (GetMaxIndex + 1) would not.
    last = make_array('last', 1)
    last.message_id = 2 ** 31 - 1
    reply = store(last)
    assert not reply.success and reply.message_id == 0
    assert 'message_id 2147483647 is above 2147483646' in reply.message
    assert db.collection.count_documents({}) == 0 and get_max().max_index == 0
    top = make_array('top', 2)
    top.message_id = 2 ** 31 - 2
    reply = store(top)
    assert reply.success and reply.message_id == 2 ** 31 - 2
    assert get_max().max_index == 2 ** 31 - 2
    # No id left to assign: refused (service and topic), nothing stored, GetMaxIndex still answers.
    reply = store(make_array('next', 3))
    assert not reply.success and reply.message_id == 0 and 'no message_id left' in reply.message
    pub = rospy_node.Publisher('/test_dbf_6/pom_array', pom_Array, queue_size=10)
    wait_for(lambda: pub.get_num_connections() > 0, 10, what='database subscribing ~pom_array')
    pub.publish(make_array('topic', 4))
    wait_for(lambda: node.log().count('no message_id left') >= 2, 10, what='the topic array refused in the log')
    assert get_max().max_index == 2 ** 31 - 2
    reply = store(make_array('free', 5))           # a free id below the top is still taken as asked
    assert not reply.success
    free = make_array('free', 5)
    free.message_id = 7
    assert store(free).message_id == 7
    assert [(d['message_id'], d['header']['frame_id']) for d in db.iter_all()] == [(7, 'free'), (2 ** 31 - 2, 'top')]
    assert node.running()
    db.close()


def test_get_max_index_works_with_ids_beyond_int32_left_by_an_older_version(
        start_node, rospy_node, mongo_server, tmp_path):
    db = ArrayHistory(mongo_server.uri)
    db.insert(make_array('old', 1), message_id=5)
    # An older version stored a requested 2**31 - 1, assigned 2**31 after it and raised the counter.
    db.collection.insert_many([to_document(make_array('old', seq), message_id=i)
                               for seq, i in ((2, 2 ** 31 - 1), (3, 2 ** 31))])
    db.counters.update_one({'_id': db.counter_id}, {'$set': {'max_index': 2 ** 31}})
    # ... and spooled an array under 2**32 while the server was away.
    spool_path = tmp_path / 'spool' / 'db.spool'
    spool_path.parent.mkdir()
    with Spool(str(spool_path)) as spool:
        spool.append(to_document(make_array('spooled', 4), message_id=2 ** 32))
    node = start_database(start_node, rospy_node, mongo_server, tmp_path, '/test_dbf_7')
    get_max = rospy_node.ServiceProxy('/test_dbf_7/get_max_index', GetMaxIndex)
    store = rospy_node.ServiceProxy('/test_dbf_7/store', StorePomArray)
    wait_for(lambda: not spool_path.stat().st_size, 30, what='the spool flushed')
    assert get_max().max_index == 6
    reply = store(make_array('new', 5))
    assert reply.success and reply.message_id == 7
    assert get_max().max_index == 7
    arrays = {m.message_id: m.header.frame_id for m in db.iter_all(as_messages=True)}
    assert arrays == {5: 'old', 6: 'spooled', 7: 'new'}
    log = node.log()
    assert 'spooled array with message_id 4294967296 (beyond the int32 range' in log and 'is stored as 6' in log
    assert 'set back to 5' in log and 'message_id above 2147483646' in log
    assert node.running()
    db.close()


# ---------------------------------------------------------------- hung server, two nodes

def freeze(server):
    """SIGSTOP: the server hangs (connections are accepted by the kernel, never answered)."""
    os.killpg(server.proc.pid, signal.SIGSTOP)


def thaw(server):
    os.killpg(server.proc.pid, signal.SIGCONT)


def settle(count, expected, timeout):
    """Wait until ``count()`` reaches ``expected`` (or ``timeout``); the checks after it say what is missing."""
    deadline = time.monotonic() + timeout
    while count() < expected and time.monotonic() < deadline:
        time.sleep(0.1)


def timed(call, *args):
    start = time.monotonic()
    result = call(*args)
    return result, time.monotonic() - start


def test_a_hung_server_is_detected_within_server_timeout_and_the_array_spooled(
        start_node, rospy_node, mongo_server, tmp_path):
    timeout_s = 1.0
    node = start_database(start_node, rospy_node, mongo_server, tmp_path, '/test_dbf_10')
    get_max = rospy_node.ServiceProxy('/test_dbf_10/get_max_index', GetMaxIndex)
    store = rospy_node.ServiceProxy('/test_dbf_10/store', StorePomArray)
    for seq in range(3):
        assert store(make_array('before', seq)).message_id == seq + 1
    spool = tmp_path / 'spool' / 'db.spool'
    freeze(mongo_server)
    try:
        top, max_s = timed(get_max)
        hung = make_array('hung', 1)
        hung.message_id = top.max_index + 1  # as the mapping node asks
        reply, store_s = timed(store, hung)
        again, again_s = timed(get_max)
        # Correctness bounds, not speed targets: without them the client's 10 s socket
        # timeout (and a driver retry) held each call for 10 s or more.
        bound = 3 * timeout_s + 1.0
        assert max_s < bound, 'GetMaxIndex took %.1f s with the server hung (server_timeout_s %.1f)' % (
            max_s, timeout_s)
        assert store_s < bound, 'the store took %.1f s with the server hung (server_timeout_s %.1f)' % (
            store_s, timeout_s)
        assert again_s < bound
        assert top.max_index == 3 and again.max_index == 3  # what the node knows
        assert reply.success and reply.message_id == 0 and 'spooled' in reply.message, reply.message
        assert spool.stat().st_size > 0
        assert node.running()
    finally:
        thaw(mongo_server)
    db = ArrayHistory(mongo_server.uri)
    wait_for(lambda: db.max_index() == 4 and not spool.stat().st_size, 30, what='the spooled array flushed')
    again = store(make_array('hung', 1))  # the same array again: answered with its id, not a copy
    assert again.success and again.message_id == 4
    assert to_message(db.find_by_id(4)).header.frame_id == 'hung'
    assert db.collection.count_documents({}) == 4
    assert 'unreachable' in node.log()
    db.close()


def test_two_database_nodes_of_one_environment_lose_nothing_and_every_id_names_its_array(
        start_node, rospy_node, mongo_server, tmp_path, ros_home):
    """Two robots (or a node beside a stale one) on one environment, server hung while both
    spool, then one node killed right after the server is back."""
    environment = 'two_robots_%s' % uuid.uuid4().hex[:8]
    params = {'mongodb_uri': mongo_server.uri, 'environment': environment, 'retry_initial_s': 0.1,
              'retry_max_s': 0.5, 'server_timeout_s': 1.0}
    a = start_node('database_node', name='/test_dbf_8a', params=params)
    b = start_node('database_node', name='/test_dbf_8b', params=params)
    for name in ('/test_dbf_8a', '/test_dbf_8b'):
        rospy_node.wait_for_service(name + '/store', 30)
    robot_a = Producer(rospy_node, '/test_dbf_8a', 'robot_a')
    robot_b = Producer(rospy_node, '/test_dbf_8b', 'robot_b')
    robot_a.run(10)
    robot_b.run(10)
    freeze(mongo_server)
    try:
        threads = [threading.Thread(target=p.run, args=(50, 10)) for p in (robot_a, robot_b)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(120)
        assert len(robot_a.acked) == len(robot_b.acked) == 60
    finally:
        thaw(mongo_server)
    time.sleep(0.05)
    b.kill9()
    db = ArrayHistory(mongo_server.uri)
    settle(lambda: db.collection.count_documents({'header.frame_id': 'robot_a'}), 60, 30)  # A's spool flushed
    b.start()  # replays its own spool (what was not flushed before the kill)
    rospy_node.wait_for_service('/test_dbf_8b/store', 30)
    settle(lambda: db.collection.count_documents({}), 120, 30)  # robot B's spool flushed after the restart
    check_exactly_once(db, [robot_a, robot_b])  # 0 lost, 0 twice, every id given names its own array
    learn_spooled_ids(db, [robot_a, robot_b])
    check_exactly_once(db, [robot_a, robot_b])
    assert sorted(list(robot_a.acked.values()) + list(robot_b.acked.values())) == list(range(1, 121))
    # One spool per node, at the default place of the environment, each locked by its node.
    spool_dir = os.path.join(ros_home, 'yolo_store', environment, 'spool')
    for node, sub in ((a, 'test_dbf_8a'), (b, 'test_dbf_8b')):
        path = os.path.join(spool_dir, sub, 'message_store.message_store.spool')
        assert os.path.isfile(path), os.listdir(spool_dir)
        with open(path + '.lock') as f:
            assert f.read().startswith('pid %d, node /%s' % (node.proc.pid, sub))
    assert a.running() and b.running()
    db.close()


def test_a_spool_held_by_another_node_is_refused_naming_the_path_and_the_holder(
        start_node, rospy_node, mongo_server, tmp_path):
    path = str(tmp_path / 'spool' / 'db.spool')
    a = start_database(start_node, rospy_node, mongo_server, tmp_path, '/test_dbf_9a')
    b = start_node('database_node', name='/test_dbf_9b',
                   params={'mongodb_uri': mongo_server.uri, 'spool_path': path})
    wait_for(lambda: not b.running(), 30, what='the second node on the same spool to exit')
    assert b.proc.returncode != 0
    assert 'spool %s is in use by pid %d, node /test_dbf_9a' % (path, a.proc.pid) in b.log(), b.log()[-2000:]
    # The holder goes on storing.
    store = rospy_node.ServiceProxy('/test_dbf_9a/store', StorePomArray)
    assert store(make_array('still_a', 1)).message_id == 1
    assert a.running()


def test_arrays_spooled_by_an_older_version_at_the_shared_default_path_are_stored(
        start_node, rospy_node, mongo_server, tmp_path, ros_home):
    environment = 'legacy_%s' % uuid.uuid4().hex[:8]
    legacy = os.path.join(ros_home, 'yolo_store', environment, 'spool', 'message_store.message_store.spool')
    os.makedirs(os.path.dirname(legacy))
    with Spool(legacy) as spool:  # acknowledged by an older version under ids 1 and 2
        for i in (1, 2):
            spool.append(to_document(make_array('legacy', i), message_id=i))
    node = start_node('database_node', name='/test_dbf_11',
                      params={'mongodb_uri': mongo_server.uri, 'environment': environment})
    rospy_node.wait_for_service('/test_dbf_11/store', 30)
    db = ArrayHistory(mongo_server.uri)
    wait_for(lambda: db.max_index() == 2, 30, what='the adopted spool flushed')
    assert [(d['message_id'], d['header']['seq']) for d in db.iter_all()] == [(1, 1), (2, 2)]
    assert os.path.getsize(legacy) == 0
    own = os.path.join(ros_home, 'yolo_store', environment, 'spool', 'test_dbf_11', 'message_store.message_store.spool')
    wait_for(lambda: os.path.getsize(own) == 0, 10, what="the node's own spool emptied")
    assert '2 arrays spooled by an older version in %s moved' % legacy in node.log()
    db.close()
