"""Two robots on one master and one database server: launch/yolo_store.launch twice, in
<group ns="robot1"> and <group ns="robot2">, each for its own environment (its own database
on the shared server), each fed a few recorded frames of fr1_desk by its own player.  The
pipelines find their own nodes by relative names: each map holds only its robot's objects,
each database only its robot's arrays, with message ids 1..n of its own."""
import pymongo
import pytest

from helpers import shared_data, wait_for
from pipeline_rig import SimTime
from roslaunch_rig import DatabaseLaunch
from yolo_store.client import ObjectMapClient
from yolo_store.msg import StageTiming
from yolo_store.srv import GetMaxIndex

pytestmark = pytest.mark.e2e     # launch files (see "Test tiers" in conftest.py)

FRAMES = 4
# robot -> (environment = its database, first frame): the second robot plays a later part of
# the sequence, after the first, so the one simulated clock only moves forward.
ROBOTS = {'robot1': ('kitchen', 30), 'robot2': ('office', 300)}


def test_two_pipelines_in_two_namespaces_keep_their_maps_apart(rospy_node, start_node, mongo_server, tmp_path):
    rospy = rospy_node
    data = shared_data('tum_fr1_desk')
    groups = {ns: (dict(environment=env, database=env, mongodb_uri=mongo_server.uri, start_server='false',
                        use_sim_time='true', cloud_topic='camera/cloud', camera_frame=ns + '_cam',
                        # the player's two frames in flight may both arrive before detection starts
                        waiting_clouds='2'),
                   # After the include: every object the few frames give is served.
                   {'object_map/min_times_seen': 1, 'object_map/poll_rate': 5.0})
              for ns, (env, _) in ROBOTS.items()}
    timings = {ns: [] for ns in ROBOTS}
    subs = [rospy.Subscriber('/%s/timing' % ns, StageTiming, timings[ns].append, queue_size=100) for ns in ROBOTS]
    client = pymongo.MongoClient(mongo_server.uri, serverSelectionTimeoutMS=10000)
    with SimTime(rospy):
        launch = DatabaseLaunch.groups(tmp_path, 'two_robots', groups)
        try:
            for ns in ROBOTS:
                for service in ('yolo/detect', 'database/store', 'object_map/get_objects'):
                    assert launch.wait_for_service(rospy, '/%s/%s' % (ns, service), 90), launch.log()[-6000:]
            for ns, (env, start) in ROBOTS.items():
                play(rospy, start_node, data, ns, start, launch)
            maps = {}
            for ns, (env, _) in ROBOTS.items():
                max_index = rospy.ServiceProxy('/%s/database/get_max_index' % ns, GetMaxIndex)().max_index
                assert max_index == FRAMES, launch.log()[-6000:]
                state = client[env].objects
                wait_for(lambda: (state.find_one({'_id': 'map_state'}) or {}).get('last_message_id', -1) >= max_index,
                         60, what='the %s map to fuse its %d arrays' % (ns, max_index))
                maps[ns] = ObjectMapClient('/%s/object_map' % ns, timeout=20).get_objects()
        finally:
            for sub in subs:
                sub.unregister()
            launch.stop()

    for ns, (env, _) in ROBOTS.items():
        mine = [t for t in timings[ns] if t.node == '/%s/object_mapping' % ns]
        assert len(mine) == FRAMES and not [t for t in mine if 'skipped' in t.stages], launch.log()[-6000:]
        stamps = sorted(t.header.stamp for t in mine)
        # The environment's database holds exactly this robot's arrays, ids 1..n once each,
        # stored by this robot's mapping node.
        arrays = list(client[env].message_store.find({'_meta.stored_type': 'yolo_store/pom_Array'}))
        assert sorted(a['message_id'] for a in arrays) == list(range(1, FRAMES + 1))
        assert {a['_meta']['inserted_by'] for a in arrays} == {'/%s/object_mapping' % ns}
        assert sorted(t.message_id for t in mine) == list(range(1, FRAMES + 1))
        assert sorted((a['header']['stamp']['secs'], a['header']['stamp']['nsecs']) for a in arrays) == \
            [(s.secs, s.nsecs) for s in stamps]
        # The map: objects, and only ones seen in this robot's frames.
        assert maps[ns], 'no objects in the %s map' % ns
        for o in maps[ns]:
            assert stamps[0] <= o.first_seen and o.last_seen <= stamps[-1], (ns, o.label, o.first_seen, o.last_seen)
    # The two rooms were seen at different times: no object is in both maps.
    first = {(o.first_seen, o.label) for o in maps['robot1']}
    assert not first & {(o.first_seen, o.label) for o in maps['robot2']}
    client.close()


def play(rospy, start_node, data, ns, start, launch):
    """FRAMES frames from ``start`` in lock-step by a player in ``ns``; stopped once done
    (its clock would otherwise go on beside the next player's)."""
    from std_msgs.msg import Bool
    done = []
    sub = rospy.Subscriber('/%s/play_tum/done' % ns, Bool, lambda m: done.append(m.data), queue_size=1)
    player = start_node('play_tum', name='/%s/play_tum' % ns, params=dict(
        data=data, mode='lockstep', max_frames=FRAMES, start_frame=start, cloud_topic='camera/cloud',
        image_topic='camera/image', camera_info_topic='camera/camera_info', camera_frame=ns + '_cam',
        # Both the mapping node and the map node (its evidence) read the cloud.
        map_frame='map', lockstep_timeout=20.0, linger=-1, min_subscribers=2,
        wait_for=['yolo/detect', 'database/store', 'object_map/get_objects']))
    try:
        wait_for(lambda: done, 60 + 10 * FRAMES, what='%s: %d frames played (player log: %s\n%s)' % (
            ns, FRAMES, player.log()[-2000:], launch.log()[-4000:]))
    finally:
        sub.unregister()
    log = player.log()
    assert 'done: %d frames published' % FRAMES in log and '0 lock-step timeouts' in log, (
        log + '\n---- launch ----\n' + launch.log()[-8000:])
    player.stop()
