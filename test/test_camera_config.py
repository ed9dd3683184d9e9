"""Per-sequence camera: ``tum.read_camera`` (camera.yaml over config/player.yaml, launch
arguments over both), and the player and the demo back-projecting a converted sequence (depth in
millimetres, half resolution) to the same points as the original fr1/desk frames."""
import os
import shutil
import subprocess

import cv2
import numpy as np
import pytest
import yaml

from helpers import REPO, shared_data, wait_for
from yolo_store.conversions import tum
from yolo_store.conversions.cloud import cloud_to_arrays, depth_to_xyz
from yolo_store.evaluation.map_quality import load_entries

from test_tum_player import Capture, player_params

FR1 = dict(depth_scale=5000.0, fx=525.0, fy=525.0, cx=319.5, cy=239.5)
# fr1/desk subsampled by 2 (pixel u' is pixel 2u' of the original): the same rays.
HALF = dict(depth_scale=1000.0, fx=262.5, fy=262.5, cx=159.75, cy=119.75)


def write_camera(folder, text):
    path = os.path.join(str(folder), 'camera.yaml')
    with open(path, 'w') as f:
        f.write(text)
    return path


# ---------------------------------------------------------------------- read_camera (pure)
def test_no_camera_yaml_gives_the_defaults(tmp_path):
    assert tum.read_camera(str(tmp_path)) == FR1
    mine = dict(depth_scale=1000, fx=570.3, fy=570.3, cx=320, cy=240)
    camera = tum.read_camera(str(tmp_path), mine)
    assert camera == mine and all(type(v) is float for v in camera.values())


def test_camera_yaml_overrides_the_defaults(tmp_path):
    write_camera(tmp_path, 'depth_scale: 1000\nfx: 262.5\nfy: 262.5\ncx: 159.75\ncy: 119.75\n')
    assert tum.read_camera(str(tmp_path)) == HALF
    assert tum.read_camera(str(tmp_path), dict(FR1, fx=600.0)) == HALF


def test_a_partial_camera_yaml_keeps_the_other_defaults(tmp_path):
    write_camera(tmp_path, '# Kinect v1 recording in millimetres\ndepth_scale: 1000\n')
    assert tum.read_camera(str(tmp_path)) == dict(FR1, depth_scale=1000.0)


def test_overrides_win_over_camera_yaml(tmp_path):
    write_camera(tmp_path, 'depth_scale: 2000\nfx: 500\n')
    camera = tum.read_camera(str(tmp_path), FR1, dict(depth_scale=1000))
    assert camera == dict(FR1, depth_scale=1000.0, fx=500.0)


@pytest.mark.parametrize('text, words', [
    ('depth_scale: 1000\nfz: 525\n', ["unknown key 'fz'", 'depth_scale, fx, fy, cx, cy']),
    ('fx: abc\n', ['fx must be a number', "'abc'"]),
    ('fx: "525"\n', ['fx must be a number', "'525'"]),
    ('cy: true\n', ['cy must be a number']),
    ('fy: [525, 525]\n', ['fy must be a number']),
    ('depth_scale: 0\n', ['depth_scale must be a positive number', '0.0']),
    ('cx: -319.5\n', ['cx must be a positive number', '-319.5']),
    ('fx: .nan\n', ['fx must be a positive number', 'nan']),
    ('depth_scale: .inf\n', ['depth_scale must be a positive number', 'inf']),
    ('- 525\n- 525\n', ['expected a mapping']),
    ('', ['is empty']),
    ('fx: [525\n', ['cannot read it']),
])
def test_a_bad_camera_yaml_is_a_clear_error(tmp_path, text, words):
    path = write_camera(tmp_path, text)
    with pytest.raises(tum.CameraConfigError) as e:
        tum.read_camera(str(tmp_path))
    message = str(e.value)
    assert path in message
    for w in words:
        assert w in message


def test_bad_defaults_or_overrides_are_named(tmp_path):
    with pytest.raises(tum.CameraConfigError, match=r'^player\.yaml: fx must be a positive number'):
        tum.read_camera(str(tmp_path), dict(FR1, fx=-1), defaults_from='player.yaml')
    with pytest.raises(tum.CameraConfigError, match=r'^player\.yaml: cx, cy missing'):
        tum.read_camera(str(tmp_path), dict(depth_scale=1, fx=1, fy=1), defaults_from='player.yaml')
    with pytest.raises(tum.CameraConfigError, match=r"^~camera_override: unknown key 'scale'"):
        tum.read_camera(str(tmp_path), FR1, dict(scale=1000), overrides_from='~camera_override')
    # A bad override is an error even with a good camera.yaml.
    write_camera(tmp_path, 'depth_scale: 1000\n')
    with pytest.raises(tum.CameraConfigError, match=r"^~camera_override: fx must be a number, got 'abc'"):
        tum.read_camera(str(tmp_path), FR1, dict(fx='abc'), overrides_from='~camera_override')


# ---------------------------------------------------------------------- a converted sequence
N_FRAMES = 5


@pytest.fixture
def half_mm_sequence(tmp_path):
    return convert_half_mm(tmp_path, N_FRAMES)


def convert_half_mm(tmp_path, n_frames):
    """The first frames of fr1/desk as another camera would store them: every second pixel
    (320x240, intrinsics halved) and depth in millimetres (value / 5, rounded), with a
    camera.yaml saying so. Returns (folder, original frames)."""
    data = shared_data('tum_fr1_desk')
    frames = tum.read_frames(data)[:n_frames]
    folder = tmp_path / 'half_mm'
    (folder / 'rgb').mkdir(parents=True)
    (folder / 'depth').mkdir()
    rows = []
    for f in frames:
        name = os.path.splitext(os.path.basename(f.rgb_path))[0] + '.png'
        rgb = cv2.imread(f.rgb_path, cv2.IMREAD_COLOR)[::2, ::2]
        raw = cv2.imread(f.depth_path, cv2.IMREAD_UNCHANGED)[::2, ::2]
        mm = np.round(raw / 5.0).astype(np.uint16)
        assert np.array_equal(mm == 0, raw == 0)
        assert cv2.imwrite(str(folder / 'rgb' / name), rgb)
        assert cv2.imwrite(str(folder / 'depth' / name), mm)
        rows.append('%.6f rgb/%s %.6f depth/%s' % (f.rgb_stamp, name, f.depth_stamp, name))
    (folder / 'associations.txt').write_text('\n'.join(rows) + '\n')
    shutil.copy(os.path.join(data, 'groundtruth.txt'), str(folder / 'groundtruth.txt'))
    write_camera(folder, '# Kinect v1, millimetres, half resolution\n'
                 'depth_scale: 1000\nfx: 262.5\nfy: 262.5\ncx: 159.75\ncy: 119.75\n')
    return str(folder), frames


def original_xyz(frame):
    """fr1/desk's own back-projection of a frame, at the pixels the converted frame kept."""
    return depth_to_xyz(tum.load_depth(frame.depth_path, 5000.0), 525.0, 525.0, 319.5, 239.5)[::2, ::2]


def config_player_params(ns, data, **kw):
    """config/player.yaml (depth_scale 5000, fx 525, ...) with the test's topics and names,
    as demo.launch gives them to the player."""
    with open(os.path.join(REPO, 'config', 'player.yaml')) as f:
        params = yaml.safe_load(f)
    assert params['depth_scale'] == 5000.0 and params['fx'] == 525.0
    params.update(player_params(ns, data, **kw))
    return params


def play_and_ack(rospy, cap, n, timing, timeout=30):
    """Acknowledge each of ``n`` lock-step clouds as it arrives; the clouds in order."""
    from yolo_store.msg import StageTiming
    for i in range(n):
        wait_for(lambda: len(cap.cloud_order) > i, timeout, what='cloud %d' % i)
        ack = StageTiming(node='object_mapping', stages=['total'], ms=[1.0])
        ack.header.stamp = cap.clouds[cap.cloud_order[i]].header.stamp
        timing.publish(ack)
    return [cap.clouds[k] for k in cap.cloud_order]


def test_player_replays_a_millimetre_half_resolution_sequence(rospy_node, start_node, half_mm_sequence):
    """camera.yaml alone (config/player.yaml unchanged, no override) makes the player publish
    the original sequence's points (within the 0.5 mm of rounding to millimetres) and the
    sequence's CameraInfo; the demo's floor cloud uses the same values."""
    rospy = rospy_node
    from yolo_store.nodes import demo
    from yolo_store.evaluation import demo_report
    from yolo_store.msg import StageTiming
    folder, frames = half_mm_sequence
    ns, name = '/test_camera_half', 'test_camera_half'
    cap = Capture(rospy, ns, name)
    timing = rospy.Publisher(ns + '/timing', StageTiming, queue_size=10)
    player = start_node('play_tum', name=name, params=config_player_params(
        ns, folder, lockstep_timeout=30.0, camera_frame='test_player_cam_half'))
    try:
        clouds = play_and_ack(rospy, cap, N_FRAMES, timing)
        wait_for(lambda: cap.done is True, 20, what='the player to report done')
        assert [c.header.stamp.to_nsec() for c in clouds] == [rospy.Time.from_sec(f.stamp).to_nsec()
                                                              for f in frames]
        for f, cloud in zip(frames, clouds):
            assert (cloud.height, cloud.width) == (240, 320)
            xyz, _ = cloud_to_arrays(cloud)
            expected = original_xyz(f)
            assert np.array_equal(np.isnan(xyz[:, :, 2]), np.isnan(expected[:, :, 2]))
            ok = np.isfinite(expected[:, :, 2])
            assert ok.sum() > 0.5 * ok.size
            np.testing.assert_allclose(xyz[ok], expected[ok], rtol=0, atol=1e-3)
            key = cloud.header.stamp.to_nsec()
            wait_for(lambda: key in cap.infos, 10, what='camera info')
            info = cap.infos[key]
            assert (info.width, info.height) == (320, 240)
            assert list(info.K) == [262.5, 0, 159.75, 0, 262.5, 119.75, 0, 0, 1]
        assert 'depth = PNG value / 1000, fx 262.5 fy 262.5 cx 159.75 cy 119.75 (%s/camera.yaml)' % folder \
            in player.log()
        # The demo back-projects the sequence for its top view with what the player used.
        camera = demo.player_camera('/' + name, folder)
        assert camera == HALF
        points, _ = demo_report.floor_cloud(folder, every=1, stride=3, depth_scale=camera['depth_scale'],
                                            intrinsics=camera, max_range=100.0)
        original, _ = demo_report.floor_cloud(shared_data('tum_fr1_desk'), every=1, stride=6,
                                              max_frames=N_FRAMES, max_range=100.0)
        assert points.shape == original.shape and len(points) > 1000
        np.testing.assert_allclose(points, original, rtol=0, atol=1e-3)
    finally:
        cap.close()


def test_launch_override_wins_over_camera_yaml(rospy_node, start_node, half_mm_sequence):
    """~camera_override (what demo.launch's arguments set) over camera.yaml: a camera.yaml with a
    wrong depth scale, corrected by the override, gives the original points."""
    rospy = rospy_node
    from yolo_store.msg import StageTiming
    folder, frames = half_mm_sequence
    write_camera(folder, 'depth_scale: 2000\nfx: 262.5\nfy: 262.5\ncx: 159.75\ncy: 119.75\n')
    ns, name = '/test_camera_override', 'test_camera_override'
    cap = Capture(rospy, ns, name)
    timing = rospy.Publisher(ns + '/timing', StageTiming, queue_size=10)
    start_node('play_tum', name=name, params=config_player_params(
        ns, folder, max_frames=1, lockstep_timeout=30.0, camera_frame='test_player_cam_override',
        camera_override=dict(depth_scale=1000)))
    try:
        cloud, = play_and_ack(rospy, cap, 1, timing)
        xyz, _ = cloud_to_arrays(cloud)
        expected = original_xyz(frames[0])
        ok = np.isfinite(expected[:, :, 2])
        np.testing.assert_allclose(xyz[ok], expected[ok], rtol=0, atol=1e-3)
        assert rospy.get_param('/%s/camera' % name) == HALF
    finally:
        cap.close()


@pytest.mark.parametrize('params, words', [
    (dict(), ['camera.yaml: fx must be a number', "'abc'"]),
    (dict(camera_override=dict(fx=-5)), ['~camera_override: fx must be a positive number']),
])
def test_player_refuses_a_bad_camera(rospy_node, start_node, half_mm_sequence, params, words):
    folder, _ = half_mm_sequence
    if not params:
        write_camera(folder, 'depth_scale: 1000\nfx: abc\n')
    player = start_node('play_tum', name='test_camera_bad', params=dict(data=folder, **params))
    wait_for(lambda: not player.running(), 30, what='the player to exit')
    assert player.proc.returncode != 0
    for w in words:
        assert w in player.log()


def test_demo_launch_arguments_set_the_overrides():
    """demo.launch passes depth_scale/fx/fy/cx/cy to the player as ~camera_override only when given."""
    def player_params_of(*args):
        cmd = ['roslaunch', '--dump-params', os.path.join(REPO, 'launch', 'demo.launch'), 'data:=/nowhere']
        out = subprocess.run(cmd + list(args), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                             timeout=60)
        assert out.returncode == 0, out.stdout
        params = yaml.safe_load(out.stdout)
        return {k[len('/play_tum/'):]: v for k, v in params.items() if k.startswith('/play_tum/')}

    plain = player_params_of()
    assert not any(k.startswith('camera_override') for k in plain)
    assert (plain['depth_scale'], plain['fx'], plain['cy']) == (5000.0, 525.0, 239.5)   # config/player.yaml
    given = player_params_of('depth_scale:=1000', 'fx:=570.3', 'cy:=240')
    assert {k: v for k, v in given.items() if k.startswith('camera_override')} == {
        'camera_override/depth_scale': 1000, 'camera_override/fx': 570.3, 'camera_override/cy': 240}


@pytest.mark.e2e     # tools/demo.sh
def test_demo_refuses_a_bad_camera_yaml_before_starting(half_mm_sequence, tmp_path):
    """make demo DATA=<folder> checks the folder's camera.yaml first (exit 2, nothing started)."""
    folder, _ = half_mm_sequence
    path = write_camera(folder, 'depth_scale: 1000\nfocal: 525\n')
    # An output folder that cannot be made: a demo.sh that missed the bad file stops there
    # (exit 1) instead of starting the pipeline.
    (tmp_path / 'a_file').write_text('')
    out = subprocess.run(['bash', os.path.join(REPO, 'tools', 'demo.sh'), folder], stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True, timeout=120, cwd=REPO,
                         env=dict(os.environ, DEMO_OUT=str(tmp_path / 'a_file' / 'demo_out')))
    assert out.returncode == 2, out.stdout
    assert "demo: %s: unknown key 'focal'" % path in out.stdout


@pytest.mark.e2e     # tools/demo.sh
def test_make_demo_maps_a_sequence_with_its_own_camera_yaml(tmp_path):
    """tools/demo.sh (make demo DATA=folder) on the converted sequence, nothing edited: the
    objects stand where fr1/desk's objects stand, on the desk 0.75 m high (depth read with
    fr1's scale and intrinsics would put them far off)."""
    folder, frames = convert_half_mm(tmp_path, 20)
    env = dict(os.environ, DEMO_OUT=str(tmp_path / 'demo_out'), MAX_FRAMES=str(len(frames)), DEMO_RVIZ='off')
    env.pop('DISPLAY', None)
    out = subprocess.run(['bash', os.path.join(REPO, 'tools', 'demo.sh'), folder], stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True, timeout=300, cwd=REPO, env=env)
    assert out.returncode == 0, out.stdout[-3000:]
    assert 'sequence done: %d frames through the mapping node' % len(frames) in out.stdout
    objects = load_entries(str(tmp_path / 'demo_out' / 'objects.csv'))
    assert objects, out.stdout[-3000:]
    for o in objects:
        assert 0.6 < o.z < 1.3 and -1.5 < o.x < 1.5 and -0.5 < o.y < 2.6, o
