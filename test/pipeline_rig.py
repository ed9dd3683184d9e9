"""The whole pipeline of real nodes in one namespace of the test master: database node (on a
real server), YOLO detector, object mapping node, map node, on simulated time, fed by the
sequence player (lock-step) or by anything publishing the cloud and tf.  The nodes find each
other by their default (relative) names, as yolo_store.launch in a namespace does."""
import os

import yaml

from helpers import REPO, wait_for
from yolo_store.node_params import PlayerParams
from yolo_store.storage.object_store import ObjectStore
from yolo_store.msg import StageTiming


def config(name):
    with open(os.path.join(REPO, 'config', name)) as f:
        return yaml.safe_load(f) or {}



def subscribe_timings(rospy, ns):
    """(subscriber, mapping node timings, map node timings) of ``ns``/timing: both nodes
    report on the same topic, the map node once per fused update."""
    timings, map_timings = [], []
    sub = rospy.Subscriber(ns + '/timing', StageTiming, lambda m: (
        timings if m.node.endswith('/object_mapping') else map_timings).append(m), queue_size=100)
    return sub, timings, map_timings

class Pipeline:
    def __init__(self, rospy, start_node, ns, uri, tmp_path):
        self.rospy, self.start_node, self.ns, self.uri, self.tmp = rospy, start_node, ns, uri, tmp_path
        self.camera_frame = ns.strip('/') + '_cam'
        self.database = 'message_store'
        self.nodes = []

    def start(self, run=0, database='message_store', **mapping_params):
        """Start the nodes; ``mapping_params`` override the mapping node's config."""
        ns = self.ns
        self.database = database
        db = config('database.yaml')
        db.update(mongodb_uri=self.uri, database=database,
                  spool_path=str(self.tmp / ('%s_%d.spool' % (ns.strip('/'), run))))
        mapping = config('object_mapping.yaml')
        # The player's frames in flight may all arrive before the detector takes one (as demo.launch).
        mapping.update(cloud_topic='cloud', camera_frame=self.camera_frame, map_frame='map',
                       waiting_clouds=PlayerParams().frames_in_flight)
        mapping.update(mapping_params)
        fusion = config('object_map.yaml')
        fusion.update(mongodb_uri=self.uri, database=database, map_frame='map', poll_rate=5.0)
        self.nodes = [
            self.start_node('database_node', name=ns + '/database', params=db),
            self.start_node('yolo_node', name=ns + '/yolo', params=config('detector.yaml')),
            self.start_node('object_mapping_node', name=ns + '/object_mapping', params=mapping),
            self.start_node('object_map_node', name=ns + '/object_map', params=fusion),
        ]
        for service in ('database/store', 'yolo/detect', 'object_map/get_objects'):
            self.rospy.wait_for_service('%s/%s' % (ns, service), 90)
        return self

    def stop(self):
        for n in self.nodes:
            n.stop()
        self.nodes = []

    def logs(self):
        return '\n'.join('---- %s ----\n%s' % (n.name, n.log()[-3000:]) for n in self.nodes)

    def play(self, data, frames, name, start_frame=0, **params):
        """Play ``frames`` frames in lock-step (a player ``name`` in the pipeline's namespace);
        returns the player once it is done."""
        from std_msgs.msg import Bool
        done = []
        sub = self.rospy.Subscriber('%s/%s/done' % (self.ns, name), Bool, lambda m: done.append(m.data), queue_size=1)
        p = dict(data=data, mode='lockstep', max_frames=frames, start_frame=start_frame,
                 cloud_topic='cloud', image_topic='image', camera_info_topic='camera_info', timing_topic='timing',
                 camera_frame=self.camera_frame, map_frame='map', lockstep_timeout=20.0,
                 wait_for=['yolo/detect', 'database/store', 'object_map/get_objects'], linger=-1)
        p.update(params)
        player = self.start_node('play_tum', name='%s/%s' % (self.ns, name), params=p)
        try:
            wait_for(lambda: done, 60 + 10 * frames, what='%d frames played (player log: %s\n%s)' % (
                frames, player.log()[-2000:], self.logs()))
        finally:
            sub.unregister()
        return player

    def wait_fused(self, timeout=60):
        """Until the map node has fused every stored array; returns the map's objects."""
        from yolo_store.srv import GetMaxIndex
        max_index = self.rospy.ServiceProxy(self.ns + '/database/get_max_index', GetMaxIndex)().max_index
        store = ObjectStore(self.uri, self.database)
        try:
            wait_for(lambda: (store.collection.find_one({'_id': 'map_state'}) or {}).get('last_message_id', -1)
                     >= max_index, timeout, what='the map node to fuse %d arrays' % max_index)
        finally:
            store.close()
        return self.objects()

    def objects(self):
        from yolo_store.client import ObjectMapClient
        return sorted(ObjectMapClient(self.ns + '/object_map', timeout=20).get_objects(), key=lambda o: o.id)


class SimTime:
    """/use_sim_time on the test master while nodes of one test run on the player's clock
    (this test process itself stays on wall time: it was initialised before)."""

    def __init__(self, rospy):
        self.rospy = rospy

    def __enter__(self):
        self.rospy.set_param('/use_sim_time', True)
        return self

    def __exit__(self, *exc):
        self.rospy.delete_param('/use_sim_time')
