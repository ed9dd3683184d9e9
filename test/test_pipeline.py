"""30 frames of fr1/desk through the real nodes (master, database on a real server, detector,
mapper, map node) on the player's clock; then a restart from the persisted map and a second run."""
import numpy as np
import pytest

from helpers import shared_data, wait_for
from pipeline_rig import Pipeline, SimTime, subscribe_timings
from yolo_store.evaluation.demo_report import floor_cloud

FRAMES = 30
pytestmark = pytest.mark.e2e     # the whole pipeline (see "Test tiers" in conftest.py)

START = 30      # frames 30-59: the camera sweeps over the keyboard and the monitors


def as_tuple(o):
    return (o.id, o.label, o.shape, o.position.x, o.position.y, o.position.z, o.size.x, o.size.y, o.size.z,
            o.weight, o.times_seen)


def test_thirty_frames_then_a_second_run_from_the_persisted_map(rospy_node, start_node, mongo_server, tmp_path):
    rospy = rospy_node
    data = shared_data('tum_fr1_desk')
    ns = '/t_pipe'
    sub, timings, map_timings = subscribe_timings(rospy, ns)
    with SimTime(rospy):
        pipe = Pipeline(rospy, start_node, ns, mongo_server.uri, tmp_path).start()
        player = pipe.play(data, FRAMES, 't_pipe_player', start_frame=START)
        log = player.log()
        assert 'done: %d frames published' % FRAMES in log and '0 lock-step timeouts' in log, log
        first = pipe.wait_fused()
        player.stop()
        assert len(timings) == FRAMES, pipe.logs()
        assert not [t for t in timings if 'skipped' in t.stages], pipe.logs()
        newest = max(t.header.stamp for t in timings)
        wait_for(lambda: map_timings and max(t.header.stamp for t in map_timings) == newest, 10,
                 what='the map node timing of the last frame')
        assert {t.node for t in map_timings} == {ns + '/object_map'}
        assert all('fusion' in t.stages for t in map_timings)

        # Plausible places: the desk's monitor and keyboard are there; every object is at table or
        # monitor height and sits on (or just behind) points the camera measured.
        labels = [o.label for o in first]
        assert {'tvmonitor', 'keyboard'} <= set(labels), labels
        assert 'person' not in labels
        points, _ = floor_cloud(data, every=3, stride=4, max_frames=START + FRAMES)
        for o in first:
            c = np.array([o.position.x, o.position.y, o.position.z])
            assert 0.4 < c[2] < 1.5, (o.label, c)
            nearest = np.min(np.linalg.norm(points - c, axis=1))
            assert nearest < 0.3, (o.label, c, nearest)
            assert 0.0 < o.size.x < 1.5 and 0.0 < o.size.z < 1.5, (o.label, o.size)
        keyboard = max((o for o in first if o.label == 'keyboard'), key=lambda o: o.times_seen)
        monitor = max((o for o in first if o.label == 'tvmonitor'), key=lambda o: o.times_seen)
        assert keyboard.position.z < monitor.position.z    # the keyboard lies on the desk below the screen

        # Everything down, the database server too; up again: the persisted map comes back identical.
        pipe.stop()
        mongo_server.restart()
        pipe.start(run=1)
        wait_for(lambda: len(pipe.objects()) == len(first), 30, what='the restored map')
        restored = pipe.objects()
        assert [as_tuple(o) for o in restored] == [as_tuple(o) for o in first]

        # The second run over the same frames re-observes the same objects: no new ones, each in place.
        timings.clear()
        pipe.play(data, FRAMES, 't_pipe_player2', start_frame=START).stop()
        second = pipe.wait_fused()
        sub.unregister()
        pipe.stop()
    assert len(timings) == FRAMES
    assert sorted(o.label for o in second) == sorted(labels)
    # Every object is there again, in place; the established ones (seen 5 times or more) keep
    # their ids.  One seen only a few times may have merged into the object it coincides with
    # (a keyboard the detector also called a laptop) and come back as a new object in place.
    def position(o):
        return np.array([o.position.x, o.position.y, o.position.z])
    by_id = {o.id: o for o in second}
    for o in first:
        shift = min(np.linalg.norm(position(a) - position(o)) for a in second if a.label == o.label)
        assert shift < 0.05, (o.label, shift)
        if o.times_seen >= 5:
            again = by_id[o.id]
            assert again.label == o.label and np.linalg.norm(position(again) - position(o)) < 0.05
            # Each of its boxes again (but one that now coincides with the grown object of
            # another class it overlaps: the keyboard's box with its laptop twin), plus those
            # of such a rarely seen object.
            assert 2 * o.times_seen - 1 <= again.times_seen <= 2 * o.times_seen + 4, (
                o.label, o.times_seen, again.times_seen)
