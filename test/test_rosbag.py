"""`rosbag record` of the player's topics during a live run, then `rosbag play --clock` of that bag
through a fresh pipeline: the same map."""
import signal
import subprocess

import pytest

from helpers import shared_data, wait_for
from pipeline_rig import Pipeline, SimTime, subscribe_timings
from yolo_store.storage.local_server import LocalServer

pytestmark = pytest.mark.e2e     # the whole pipeline and rosbag (see "Test tiers" in conftest.py)

FRAMES = 20
START = 40


def as_tuple(o):
    return (o.label, o.shape, round(o.position.x, 9), round(o.position.y, 9), round(o.position.z, 9),
            round(o.size.x, 9), round(o.size.y, 9), round(o.size.z, 9), o.weight, o.times_seen)


def test_recorded_bag_gives_the_same_map(rospy_node, start_node, mongo_server, tmp_path):
    rospy = rospy_node
    data = shared_data('tum_fr1_desk')
    ns = '/t_bag'
    bag = tmp_path / 'session.bag'
    topics = [ns + '/cloud', ns + '/image', ns + '/camera_info', '/tf']
    sub, timings, map_timings = subscribe_timings(rospy, ns)
    with SimTime(rospy):
        live = Pipeline(rospy, start_node, ns, mongo_server.uri, tmp_path).start()
        record = subprocess.Popen(['rosbag', 'record', '-O', str(bag), '__name:=t_bag_record'] + topics,
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            # rosbag record subscribes to each topic once it is advertised; the player waits for it.
            # Two cloud subscribers (the mapping node and rosbag record) before the first frame.
            player = live.play(data, FRAMES, 't_bag_player', start_frame=START, min_subscribers=2)
            live_map = live.wait_fused()
        finally:
            record.send_signal(signal.SIGINT)
            out, _ = record.communicate(timeout=30)
        player.stop()
        live.stop()
        assert len(timings) == FRAMES and not [t for t in timings if 'skipped' in t.stages], live.logs()

        info = subprocess.run(['rosbag', 'info', '--yaml', '--key=topics', str(bag)], capture_output=True,
                              text=True, timeout=60)
        counts = {t['topic']: t['messages'] for t in __import__('yaml').safe_load(info.stdout)}
        assert counts[ns + '/cloud'] == FRAMES and counts[ns + '/image'] == FRAMES, (counts, out)

        # A fresh database, a fresh pipeline, and the bag instead of the player. Slowed down so
        # the mapping node takes every cloud (it keeps only the newest while busy, like on the robot).
        second = LocalServer(data_dir=str(tmp_path / 'db2')).start()
        try:
            timings.clear()
            replay = Pipeline(rospy, start_node, ns, second.uri, tmp_path).start(run=1)
            wait_for(lambda: _subscribers(ns + '/cloud'), 30, what='the mapping node to subscribe to the cloud')
            play = subprocess.run(['rosbag', 'play', '--clock', '-r', '0.06', '-d', '0.5', '--quiet', str(bag),
                                   '__name:=t_bag_play'], capture_output=True, text=True, timeout=120)
            assert play.returncode == 0, play.stdout + play.stderr
            wait_for(lambda: len(timings) == FRAMES, 30, what='%d clouds processed' % FRAMES)
            bag_map = replay.wait_fused()
            replay.stop()
        finally:
            second.cleanup()
    sub.unregister()
    assert not [t for t in timings if 'skipped' in t.stages], replay.logs()
    assert len(live_map) > 0
    assert sorted(as_tuple(o) for o in bag_map) == sorted(as_tuple(o) for o in live_map)



def _subscribers(topic):
    import rosgraph
    _, subs, _ = rosgraph.Master('/t_bag_test').getSystemState()
    return [n for t, nodes in subs if t == topic for n in nodes]
