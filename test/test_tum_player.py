"""play_tum over a real master: cloud layout, NaN where depth is 0, tf at the stamp equals the
interpolated ground truth, /clock, lock-step, skipped frames; the real-time pacing (pure)."""
import os
import threading
import time

import numpy as np
import pytest

from helpers import shared_data, wait_for
from yolo_store.conversions import tum
from yolo_store.conversions.cloud import cloud_to_arrays
from yolo_store.conversions.image import image_to_rgb
from yolo_store.nodes.tum_player import progress_line, wait_time, wait_until


class Capture:
    """Collects the player's messages (keyed by stamp in ns)."""

    def __init__(self, rospy, ns, player_name):
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import CameraInfo, Image, PointCloud2
        from std_msgs.msg import Bool
        from tf2_msgs.msg import TFMessage
        self.lock = threading.Lock()
        self.clouds, self.images, self.infos, self.tfs, self.clock = {}, {}, {}, {}, []
        self.clock_at_cloud = {}
        self.cloud_order = []
        self.done = None
        self.subs = [
            rospy.Subscriber(ns + '/cloud', PointCloud2, self._cloud, queue_size=100, buff_size=2 ** 26),
            rospy.Subscriber(ns + '/image', Image, lambda m: self._put(self.images, m), queue_size=100,
                             buff_size=2 ** 25),
            rospy.Subscriber(ns + '/camera_info', CameraInfo, lambda m: self._put(self.infos, m), queue_size=100),
            rospy.Subscriber('/tf', TFMessage, self._tf, queue_size=100),
            rospy.Subscriber('/clock', Clock, self._clock, queue_size=1000),
            rospy.Subscriber('/%s/done' % player_name, Bool, self._done, queue_size=1),
        ]

    def _put(self, d, m):
        with self.lock:
            d[m.header.stamp.to_nsec()] = m

    def _cloud(self, m):
        with self.lock:
            key = m.header.stamp.to_nsec()
            self.clouds[key] = m
            self.cloud_order.append(key)
            self.clock_at_cloud[key] = self.clock[-1] if self.clock else None

    def _tf(self, m):
        with self.lock:
            for t in m.transforms:
                if t.child_frame_id.startswith('test_player_cam'):
                    self.tfs[t.header.stamp.to_nsec()] = t

    def _clock(self, m):
        with self.lock:
            self.clock.append(m.clock.to_nsec())

    def _done(self, m):
        self.done = m.data

    def close(self):
        for s in self.subs:
            s.unregister()


def player_params(ns, data, **kw):
    p = dict(data=data, cloud_topic=ns + '/cloud', image_topic=ns + '/image',
             camera_info_topic=ns + '/camera_info', timing_topic=ns + '/timing',
             camera_frame=ns.strip('/') + '_cam', map_frame='map', wait_for_subscribers=20.0, linger=-1)
    p.update(kw)
    return p


def test_lockstep_frames_match_the_recording(rospy_node, start_node):
    rospy = rospy_node
    from yolo_store.msg import StageTiming
    ns = '/test_player_lock'
    data = shared_data('tum_fr1_desk')
    frames = tum.read_frames(data)[:4]
    traj = tum.Trajectory.load(os.path.join(data, 'groundtruth.txt'))
    cap = Capture(rospy, ns, 'test_player_lock')
    timing = rospy.Publisher(ns + '/timing', StageTiming, queue_size=10)
    player = start_node('play_tum', name='test_player_lock', params=player_params(
        ns, data, max_frames=4, lockstep_timeout=30.0, camera_frame='test_player_cam_lock', frames_in_flight=1))
    try:
        for i, f in enumerate(frames):
            key = rospy.Time.from_sec(f.stamp).to_nsec()
            wait_for(lambda: key in cap.clouds and key in cap.tfs, 30, what='frame %d' % i)
            # Lock-step: nothing more until this frame is acknowledged.
            rospy.sleep(0.5)
            assert len(cap.clouds) == i + 1, 'frame %d published before frame %d was acknowledged' % (i + 1, i)
            cloud = cap.clouds[key]
            assert (cloud.height, cloud.width, cloud.point_step) == (480, 640, 16)
            assert [fl.name for fl in cloud.fields] == ['x', 'y', 'z', 'rgb']
            assert cloud.header.frame_id == 'test_player_cam_lock'
            xyz, rgb = cloud_to_arrays(cloud)
            raw = __import__('cv2').imread(f.depth_path, -1)
            assert np.array_equal(np.isnan(xyz[:, :, 2]), raw == 0)
            ok = raw > 0
            np.testing.assert_allclose(xyz[:, :, 2][ok], raw[ok] / 5000.0, rtol=1e-6)
            v, u = 100, 500   # a pixel with depth: x = (u - cx) z / fx, y = (v - cy) z / fy
            if ok[v, u]:
                z = raw[v, u] / 5000.0
                np.testing.assert_allclose(xyz[v, u], [(u - 319.5) * z / 525.0, (v - 239.5) * z / 525.0, z],
                                           rtol=1e-5)
            expected_rgb = tum.load_rgb(f.rgb_path)
            assert np.array_equal(rgb, expected_rgb)
            wait_for(lambda: key in cap.images and key in cap.infos, 10, what='image and camera info')
            assert np.array_equal(image_to_rgb(cap.images[key]), expected_rgb)
            assert list(cap.infos[key].K) == [525.0, 0, 319.5, 0, 525.0, 239.5, 0, 0, 1]
            t = cap.tfs[key]
            assert t.header.frame_id == 'map'
            p, q = traj.pose_at(f.stamp)
            tr, rot = t.transform.translation, t.transform.rotation
            np.testing.assert_allclose([tr.x, tr.y, tr.z], p, atol=1e-12)
            np.testing.assert_allclose([rot.x, rot.y, rot.z, rot.w], q, atol=1e-12)
            # /clock had reached the frame's stamp when the cloud went out.
            assert cap.clock_at_cloud[key] is not None and cap.clock_at_cloud[key] >= key - 1000
            ack = StageTiming(node='object_mapping', stages=['total'], ms=[1.0])
            ack.header.stamp = cloud.header.stamp
            timing.publish(ack)
        wait_for(lambda: cap.done is True, 20, what='the player to report done')
        assert cap.cloud_order == [rospy.Time.from_sec(f.stamp).to_nsec() for f in frames]
        # The clock never goes back and runs on after the last frame (timers of other nodes).
        n = len(cap.clock)
        wait_for(lambda: len(cap.clock) > n + 5, 10, what='the clock to keep running')
        assert all(a <= b for a, b in zip(cap.clock, cap.clock[1:]))
        assert cap.clock[-1] > rospy.Time.from_sec(frames[-1].stamp).to_nsec()
        assert player.running()
    finally:
        cap.close()
    assert 'done: 4 frames published' in player.log()


def test_lockstep_keeps_frames_in_flight_unacknowledged_never_more(rospy_node, start_node):
    """frames_in_flight 2: after the first frame (alone: start-up), the next one goes out
    before the previous one is acknowledged, but never a third; in order, none lost."""
    rospy = rospy_node
    from sensor_msgs.msg import PointCloud2
    from yolo_store.msg import StageTiming
    ns = '/test_player_flight'
    data = shared_data('tum_fr1_desk')
    frames = tum.read_frames(data)[:6]
    keys = [rospy.Time.from_sec(f.stamp).to_nsec() for f in frames]
    lock = threading.Lock()
    arrivals, acked, unacked_at_arrival = [], [], []
    fourth = threading.Event()

    def on_cloud(m):
        with lock:
            arrivals.append(m.header.stamp.to_nsec())
            unacked_at_arrival.append(len(arrivals) - len(acked))
            if len(arrivals) == 4:
                fourth.set()

    cap = Capture(rospy, ns, 'test_player_flight')
    sub = rospy.Subscriber(ns + '/cloud', PointCloud2, on_cloud, queue_size=100, buff_size=2 ** 26)
    timing = rospy.Publisher(ns + '/timing', StageTiming, queue_size=10)
    player = start_node('play_tum', name='test_player_flight', params=player_params(
        ns, data, max_frames=len(frames), lockstep_timeout=30.0, camera_frame='test_player_cam_flight',
        frames_in_flight=2, min_subscribers=2))

    def ack(key):
        with lock:
            acked.append(key)
        msg = StageTiming(node='object_mapping', stages=['total'], ms=[1.0])
        msg.header.stamp = rospy.Time(nsecs=key)
        timing.publish(msg)

    try:
        wait_for(lambda: timing.get_num_connections() > 0, 20, what='the player to subscribe to the timing topic')
        wait_for(lambda: arrivals, 30, what='the first frame')
        ack(arrivals[0])
        # Acknowledge the oldest frame only once two are out: the player must not wait for it
        # before sending the second (else this stalls), nor send a third before it.
        while len(acked) < len(frames):
            n = len(acked)
            wait_for(lambda: len(arrivals) - n >= 2 or len(arrivals) == len(frames), 30,
                     what='frame %d out before frame %d is acknowledged' % (n + 1, n))
            if n == 1:   # frames 1 and 2 out, unacknowledged: frame 3 must not follow (it would within ms)
                assert not fourth.wait(1.5), 'frame 3 published with frames 1 and 2 unacknowledged'
            ack(arrivals[n])
        wait_for(lambda: cap.done is True, 20, what='the player to report done')
    finally:
        sub.unregister()
        cap.close()
    assert arrivals == keys
    assert max(unacked_at_arrival) == 2 and unacked_at_arrival[0] == 1
    assert 'done: %d frames published' % len(frames) in player.log() and '0 lock-step timeouts' in player.log()


def test_tf_lookup_at_the_cloud_stamp(rospy_node, start_node):
    """A tf2 buffer fed by the player's /tf answers map <- camera at each cloud's stamp with the
    slerp-interpolated ground truth (real-time mode)."""
    rospy = rospy_node
    import tf2_ros
    from yolo_store.conversions.transforms import pose_to_matrix, transform_to_matrix
    ns = '/test_player_rt'
    data = shared_data('tum_fr1_desk')
    traj = tum.Trajectory.load(os.path.join(data, 'groundtruth.txt'))
    buffer = tf2_ros.Buffer(cache_time=rospy.Duration(120))
    listener = tf2_ros.TransformListener(buffer)
    cap = Capture(rospy, ns, 'test_player_rt')
    start_node('play_tum', name='test_player_rt', params=player_params(
        ns, data, mode='realtime', rate=1.0, start_frame=100, max_frames=20, camera_frame='test_player_cam_rt'))
    try:
        wait_for(lambda: cap.done is True, 60, what='20 real-time frames')
        # /done and the last clouds travel on different connections.
        wait_for(lambda: len(cap.clouds) >= 10, 10, what='at least 10 of the 20 clouds')
        stamps = sorted(cap.clouds)
        # Real time drops frames a slow subscriber cannot take (as a camera does); most arrive.
        assert 10 <= len(stamps) <= 20
        for key in stamps[::3]:
            stamp = cap.clouds[key].header.stamp
            t = buffer.lookup_transform('map', 'test_player_cam_rt', stamp, rospy.Duration(2.0))
            p, q = traj.pose_at(stamp.to_sec())
            np.testing.assert_allclose(transform_to_matrix(t), pose_to_matrix(p, q), atol=1e-9)
        # Halfway between two frames tf interpolates; the ground truth at that time lies close by.
        mid = rospy.Time(nsecs=(stamps[3] + stamps[4]) // 2)   # tf has every frame's pose, dropped clouds too
        p, _ = traj.pose_at(mid.to_sec())
        t = buffer.lookup_transform('map', 'test_player_cam_rt', mid)
        assert np.linalg.norm(transform_to_matrix(t)[:3, 3] - p) < 0.005
        assert all(a <= b for a, b in zip(cap.clock, cap.clock[1:]))
    finally:
        cap.close()
        listener.unregister()


def test_frames_without_pose_or_unreadable_are_skipped(rospy_node, start_node, tmp_path):
    rospy = rospy_node
    data = shared_data('tum_fr1_desk')
    frames = tum.read_frames(data)[:6]
    folder = tmp_path / 'seq'
    folder.mkdir()
    rows = ['%.6f %s %.6f %s' % (f.rgb_stamp, f.rgb_path, f.depth_stamp, f.depth_path) for f in frames]
    rows[4] = '%.6f %s %.6f %s' % (frames[4].rgb_stamp, frames[4].rgb_path, frames[4].depth_stamp,
                                   str(tmp_path / 'missing.png'))
    (folder / 'associations.txt').write_text('\n'.join(rows) + '\n')
    # Ground truth only from the third frame on: the first two have no pose.
    gt = [line for line in open(os.path.join(data, 'groundtruth.txt')) if not line.startswith('#')]
    gt = [line for line in gt if float(line.split()[0]) > frames[1].stamp + 0.001]
    (folder / 'groundtruth.txt').write_text(''.join(gt))
    ns = '/test_player_skip'
    cap = Capture(rospy, ns, 'test_player_skip')
    player = start_node('play_tum', name='test_player_skip', params=player_params(
        ns, str(folder), mode='realtime', camera_frame='test_player_cam_skip'))
    try:
        wait_for(lambda: cap.done is True, 60, what='the player to finish')
        expected = [rospy.Time.from_sec(f.stamp).to_nsec() for f in (frames[2], frames[3], frames[5])]
        # ~done comes on its own connection and can overtake the last (5 MB) clouds.
        wait_for(lambda: len(cap.cloud_order) >= len(expected), 10, what='%d clouds' % len(expected))
        assert cap.cloud_order == expected
        log = player.log()
        assert '6 frames, 2 without a ground-truth pose (skipped)' in log
        assert 'missing.png' in log and 'cannot be read' in log
        assert player.running()
    finally:
        cap.close()


def test_missing_folder_is_a_clear_error(rospy_node, start_node, tmp_path):
    player = start_node('play_tum', name='test_player_bad', params=dict(data=str(tmp_path / 'nothing')))
    wait_for(lambda: not player.running(), 30, what='the player to exit')
    assert 'is not a TUM RGB-D sequence' in player.log()


def test_progress_line():
    line = progress_line(123, 573, 15.0, width=10)
    assert line.startswith('[##........]') and ' 123/573 frames' in line
    assert '15.0 fps' in line and 'ETA 0:30' in line          # 450 frames left at 15 fps
    assert 'no-pose 2' in progress_line(1, 10, 0.0, skipped=2) and 'ETA --:--' in progress_line(1, 10, 0.0)
    assert progress_line(10, 10, 30.0, timeouts=1).endswith('timeouts 1')


class SteppingClock:
    """A simulated clock that has moved on by ``step`` seconds at every read (as the player's
    own clock does while the waiting thread computes)."""

    def __init__(self, start, step):
        self.now, self.step, self.reads = start, step, []

    def __call__(self):
        t = self.now
        self.reads.append(t)
        self.now += self.step
        return t


def test_realtime_wait_reads_the_clock_once_per_sleep():
    """The frame is due at 0.010; the clock reads 0.000, 0.004, 0.008, 0.012. Read twice per
    sleep, the second read of the second round (0.012) is past the frame and time.sleep gets
    a negative length (``ValueError: sleep length must be non-negative``)."""
    clock = SteppingClock(0.0, 0.004)
    slept = []

    def sleep(s):
        slept.append(s)
        time.sleep(s)    # the real one: refuses a negative length, as in the crash

    wait_until(0.010, clock, rate=1.0, sleep=sleep)
    assert clock.reads == pytest.approx([0.0, 0.004, 0.008, 0.012])
    assert slept == pytest.approx([0.005, 0.005, 0.002])


def test_realtime_wait_past_deadline_does_not_sleep():
    slept = []
    wait_until(5.0, SteppingClock(5.2, 0.1), rate=1.0, sleep=slept.append)
    assert slept == []
    assert wait_time(5.0, 5.2, 1.0) == 0.0
    assert wait_time(5.0, 5.0, 1.0) == 0.0
    assert wait_time(5.0, 4.999, 0.5) == pytest.approx(0.002)   # 1 ms of sequence at half speed
    assert wait_time(5.0, 4.0, 2.0) == 0.005                    # at most one step


def test_realtime_wait_ends_on_shutdown():
    clock = SteppingClock(0.0, 0.0)    # a clock standing still
    calls = []
    wait_until(1.0, clock, rate=1.0, sleep=lambda s: None, stop=lambda: calls.append(1) or len(calls) > 3)
    assert len(clock.reads) == 3


def test_realtime_replay_of_the_whole_sequence_three_times_without_a_crash(rospy_node, start_node):
    """The whole recorded sequence at its own rate, three runs one after the other: every
    run publishes every frame with a pose and ends cleanly (the pacing once read the
    simulated clock twice and crashed with a negative sleep in 2 of 4 such runs)."""
    import re
    data = shared_data('tum_fr1_desk')
    for run in range(3):
        name = 'test_player_full%d' % run
        ns = '/' + name
        cap = Capture(rospy_node, ns, name)
        try:
            node = start_node('play_tum', name=name, params=player_params(
                ns, data, mode='realtime', rate=1.0, linger=0.5, camera_frame='test_player_cam_full'))
            node.proc.wait(180)
            log = node.log()
            assert node.proc.returncode == 0 and 'Traceback' not in log, log[-3000:]
            total, no_pose = map(int, re.search(r'(\d+) frames, (\d+) without a ground-truth pose', log).groups())
            published = int(re.search(r'done: (\d+) frames published', log).group(1))
            assert published == total - no_pose > 500, log[-2000:]
            assert cap.done is True and len(cap.clouds) > 0.5 * published   # a slow subscriber may drop some
        finally:
            cap.close()
