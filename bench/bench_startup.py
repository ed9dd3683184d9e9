#!/usr/bin/env python3
"""Start-up of the detector: ``startup_s_detector``, the seconds from ``roslaunch yolo_store
detector.launch`` (which also starts the ROS master) to the first answered ``/yolo/detect``
call on a recorded fr1/desk frame (the model loaded, the service up, one detection run).
The map's start-up, ``startup_s_map_100000``, is measured by bench_fusion.py.
"""
import os
import shutil
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(REPO, 'test'))
from helpers import stop_process_group  # noqa: E402
FRAMES = os.path.join(REPO, '..', 'shared', 'data', 'tum_fr1_desk')
TIMEOUT_S = 300


def image_message(path):
    from sensor_msgs.msg import Image
    from yolo_store.conversions.tum import load_rgb
    rgb = load_rgb(path)
    return Image(height=rgb.shape[0], width=rgb.shape[1], encoding='rgb8', step=rgb.shape[1] * 3,
                 data=rgb.tobytes())


def main():
    from yolo_store.conversions.tum import read_frames
    from yolo_store.storage.local_server import free_port
    frames = read_frames(FRAMES)
    if not frames:
        sys.exit('bench_startup: no frames in %s' % FRAMES)
    image = image_message(frames[0].rgb_path)
    home = tempfile.mkdtemp(prefix='bench_startup_')
    uri = 'http://localhost:%d' % free_port()
    os.environ.update(ROS_HOME=home, ROS_MASTER_URI=uri, ROS_HOSTNAME='localhost')
    log = open(os.path.join(home, 'launch.log'), 'wb')
    t0 = time.monotonic()
    launch = subprocess.Popen(['roslaunch', '-p', uri.rsplit(':', 1)[1], 'yolo_store', 'detector.launch'],
                              stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        import rosgraph
        import rospy
        from yolo_store.srv import Detect
        while not rosgraph.is_master_online():
            if launch.poll() is not None or time.monotonic() - t0 > TIMEOUT_S:
                sys.exit('bench_startup: no master (see %s/launch.log)' % home)
            time.sleep(0.05)
        rospy.init_node('bench_startup', anonymous=True, disable_signals=True)
        answered = None
        while answered is None and time.monotonic() - t0 < TIMEOUT_S and launch.poll() is None:
            try:
                rospy.wait_for_service('yolo/detect', timeout=1.0)
                rospy.ServiceProxy('yolo/detect', Detect)(image)
                answered = time.monotonic()
            except (rospy.ROSException, rospy.ServiceException):
                time.sleep(0.05)     # not up yet, or up and still loading
        if answered is None:
            sys.exit('bench_startup: /yolo/detect never answered (see %s/launch.log)' % home)
        print('startup_s_detector: %.2f' % (answered - t0))
        sys.stdout.flush()
    finally:
        stop_process_group(launch, 30)
        log.close()
        shutil.rmtree(home, ignore_errors=True)


if __name__ == '__main__':
    import benchdoc
    with benchdoc.recorded('startup', 'bench_startup.py', title='Start-up'):
        main()
