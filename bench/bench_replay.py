#!/usr/bin/env python3
"""replay_fps_lockstep: fr1/desk through the whole real pipeline (launch/demo.launch: local
database server, database node, detector, object mapping, map node, sequence player in
lock-step on simulated time), frames per second from the first to the last frame's timing
message. Also prints the median per stage and the wall time of the run.

    python3 bench/bench_replay.py [--data DIR] [--frames N]
"""
import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--data', default=os.path.join(REPO, '..', 'shared', 'data', 'tum_fr1_desk'))
    ap.add_argument('--frames', type=int, default=0, help='0 = the whole sequence')
    args = ap.parse_args()
    data = os.path.abspath(args.data)
    if not os.path.isdir(data):
        sys.exit('bench_replay: no sequence at %s' % data)

    from yolo_store.storage.local_server import free_port
    home = tempfile.mkdtemp(prefix='bench_replay_')
    master_port, db_port = free_port(), free_port()
    env = dict(os.environ, ROS_HOME=home, ROS_MASTER_URI='http://localhost:%d' % master_port)
    os.environ.update(ROS_HOME=home, ROS_MASTER_URI=env['ROS_MASTER_URI'])
    log = open(os.path.join(home, 'launch.log'), 'wb')
    start = time.monotonic()
    launch = subprocess.Popen(
        ['roslaunch', '-p', str(master_port), 'yolo_store', 'demo.launch', 'data:=' + data,
         'mongodb_uri:=mongodb://127.0.0.1:%d/?directConnection=true' % db_port, 'max_frames:=%d' % args.frames,
         'environment:=bench'], stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    try:
        import rosgraph
        import rospy
        from std_msgs.msg import Bool
        while not rosgraph.is_master_online() and launch.poll() is None:
            time.sleep(0.2)
        from yolo_store.msg import StageTiming
        rospy.init_node('bench_replay', disable_signals=True)
        arrivals, done = [], []
        stages = {}

        def on_timing(msg):
            if msg.node.strip('/') != 'object_mapping':     # one message per frame: the mapping node's
                return
            arrivals.append(time.monotonic())
            for name, ms in zip(msg.stages, msg.ms):
                stages.setdefault(name, []).append(ms)

        rospy.Subscriber('timing', StageTiming, on_timing, queue_size=1000)
        rospy.Subscriber('play_tum/done', Bool, lambda m: done.append(m.data), queue_size=1)
        deadline = time.monotonic() + 1800
        while not done and time.monotonic() < deadline and launch.poll() is None:
            time.sleep(0.2)
        time.sleep(1.0)
        wall = time.monotonic() - start
        if len(arrivals) < 2:
            sys.exit('bench_replay: no timing messages (see %s/launch.log)' % home)
        import numpy as np
        fps = (len(arrivals) - 1) / (arrivals[-1] - arrivals[0])
        print('replay_fps_lockstep: %.2f' % fps)
        print('replay_frames: %d' % len(arrivals))
        print('replay_skipped: %d' % len(stages.get('skipped', [])))
        for name in ('parse', 'detect', 'transform', 'lift', 'store', 'total'):
            if name in stages:
                print('replay_%s_ms_median: %.1f' % (name, float(np.median(stages[name]))))
        print('replay_wall_s: %.1f' % wall)
    finally:
        os.killpg(launch.pid, signal.SIGINT)
        try:
            launch.wait(60)
        except subprocess.TimeoutExpired:
            os.killpg(launch.pid, signal.SIGKILL)
        log.close()
        shutil.rmtree(home, ignore_errors=True)


if __name__ == '__main__':
    import benchdoc
    with benchdoc.recorded('replay', 'bench_replay.py', title='Replay'):
        main()
