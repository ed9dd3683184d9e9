"""fr1/desk through the real nodes twice, one cloud at a time (mapping node serial, player
with one frame in flight) and pipelined (the next cloud detected while the previous one is
stored, two frames in flight): the stored map is the same, array for array."""
import pymongo
import pytest

from helpers import shared_data, wait_for
from pipeline_rig import Pipeline, SimTime, subscribe_timings
from yolo_store.msg import pom_Array
from yolo_store.storage.history import ArrayHistory

FRAMES = 24
START = 30      # the camera sweeps over the keyboard and the monitors: several boxes per frame
pytestmark = pytest.mark.e2e


def content(a):
    return (a.message_id, a.header.stamp.to_nsec(), a.header.frame_id,
            [(m.element_id, m.label.name, m.label.confidence, m.x, m.y, m.z, m.lx, m.ly, m.lz) for m in a.msgs])


def replay(rospy, start_node, mongo_server, tmp_path, ns, pipelined, frames_in_flight):
    """(arrays published, arrays stored, timings) of one replay on a fresh database."""
    client = pymongo.MongoClient(mongo_server.uri)
    client.drop_database('message_store')
    client.close()
    published = []
    arrays_sub = rospy.Subscriber(ns + '/pom_array', pom_Array, published.append, queue_size=100)
    sub, timings, _ = subscribe_timings(rospy, ns)
    pipe = Pipeline(rospy, start_node, ns, mongo_server.uri, tmp_path).start(pipelined=pipelined)
    try:
        player = pipe.play(shared_data('tum_fr1_desk'), FRAMES, ns.strip('/') + '_player', start_frame=START,
                           frames_in_flight=frames_in_flight)
        log = player.log()
        assert 'done: %d frames published' % FRAMES in log and '0 lock-step timeouts' in log, log
        assert '0 acknowledged as skipped by object_mapping' in log, log
        wait_for(lambda: len(timings) == FRAMES and len(published) == FRAMES, 20,
                 what='%d timings and arrays (%s)' % (FRAMES, pipe.logs()))
        player.stop()
    finally:
        pipe.stop()
        sub.unregister()
        arrays_sub.unregister()
    history = ArrayHistory(mongo_server.uri)
    stored = list(history.iter_all(as_messages=True))
    history.close()
    return published, stored, timings


def test_pipelined_replay_stores_the_same_arrays_as_the_serial_one(rospy_node, start_node, mongo_server, tmp_path):
    with SimTime(rospy_node):
        serial = replay(rospy_node, start_node, mongo_server, tmp_path, '/t_serial', False, 1)
        piped = replay(rospy_node, start_node, mongo_server, tmp_path, '/t_piped', True, 2)
    for published, stored, timings in (serial, piped):
        assert not [t for t in timings if 'skipped' in t.stages]                  # replay_skipped 0
        assert [content(a) for a in published] == [content(a) for a in stored]   # published = stored, in order
        assert [a.message_id for a in stored] == list(range(1, FRAMES + 1))
        assert [t.header.stamp for t in timings] == [a.header.stamp for a in stored]
        assert [t.message_id for t in timings] == [a.message_id for a in stored]
        assert [s for s in timings[0].stages] == ['parse', 'detect', 'transform', 'lift', 'store', 'total']
    assert sum(len(a.msgs) for a in serial[1]) >= FRAMES    # boxes to compare, not empty arrays
    assert [content(a) for a in piped[1]] == [content(a) for a in serial[1]]
