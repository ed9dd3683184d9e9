#!/usr/bin/env python3
"""replay_fps_lockstep: fr1/desk through the whole real pipeline (launch/demo.launch: local
database server, database node, detector, object mapping, map node, sequence player in
lock-step on simulated time), frames per second from the first to the last frame's timing
message: pipelined (the mapping node detects the next cloud while the previous one is
stored, the player keeps ``frames_in_flight`` frames unacknowledged) and, in the same run,
serial (one cloud at a time, one frame in flight): replay_fps_serial and the ratio
replay_speedup_vs_serial.  Also the median per stage (pipelined), the wall time, and the
resident memory of every node after the pipelined replay, ``rss_mb_<node>`` (VmRSS of the
node's process; for a node that runs a server process, ``rss_mb_<node>_children`` is that
process's).  And the CPU time every node (with its children) spent per frame between the
first and the last timing message, ``cpu_ms_per_frame_<node>``, their sum
``cpu_ms_per_frame_all`` and what it allows on this machine's cores even if every node ran
in parallel all the time, ``replay_fps_cpu_bound`` (cores x 1000 / the sum).

    python3 bench/bench_replay.py [--data DIR] [--frames N] [--frames-in-flight K] [--no-serial]
"""
import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(REPO, 'test'))
from helpers import stop_process_group  # noqa: E402


def rss_mb(pid):
    """VmRSS of a process [MB] (0 when it is gone)."""
    try:
        with open('/proc/%d/status' % pid) as f:
            for line in f:
                if line.startswith('VmRSS:'):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def children(pid):
    """Ids of the child processes of ``pid``, theirs too."""
    out = []
    try:
        tasks = os.listdir('/proc/%d/task' % pid)
    except OSError:
        return out
    for tid in tasks:
        try:
            with open('/proc/%d/task/%s/children' % (pid, tid)) as f:
                kids = [int(k) for k in f.read().split()]
        except OSError:
            continue
        for k in kids:
            out += [k] + children(k)
    return out


def cpu_s(pid):
    """User + system CPU time of a process [s] (0 when it is gone)."""
    try:
        with open('/proc/%d/stat' % pid) as f:
            fields = f.read().rsplit(')', 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / float(os.sysconf('SC_CLK_TCK'))


def node_cpu(caller):
    """{node name: CPU seconds of its process and its children} of every node but ``caller``."""
    return {name: cpu_s(pid) + sum(cpu_s(k) for k in children(pid)) for name, pid in node_pids(caller)}


def node_memory(caller):
    """(node name, its RSS, its children's RSS) [MB] of every node on the master but ``caller``."""
    return [(name, rss_mb(pid), sum(rss_mb(k) for k in children(pid))) for name, pid in node_pids(caller)]


def node_pids(caller):
    """(node name, process id) of every node on the master but ``caller``."""
    import xmlrpc.client
    import rosgraph
    master = rosgraph.Master(caller)
    pubs, subs, srvs = master.getSystemState()
    names = sorted({n for _, nodes in pubs + subs + srvs for n in nodes} - {caller})
    out = []
    for name in names:
        try:
            code, _, pid = xmlrpc.client.ServerProxy(master.lookupNode(name)).getPid(caller)
        except (OSError, rosgraph.MasterError, xmlrpc.client.Error):
            continue      # gone meanwhile
        if code == 1:
            out.append((name, pid))
    return out


def replay(data, frames, pipelined, frames_in_flight):
    """One run of demo.launch on a fresh master and database: (fps, frames, stages, wall s,
    memory of the nodes)."""
    from yolo_store.storage.local_server import free_port
    home = tempfile.mkdtemp(prefix='bench_replay_')
    master_port, db_port = free_port(), free_port()
    env = dict(os.environ, ROS_HOME=home, ROS_MASTER_URI='http://localhost:%d' % master_port)
    os.environ.update(ROS_HOME=home, ROS_MASTER_URI=env['ROS_MASTER_URI'])
    log = open(os.path.join(home, 'launch.log'), 'wb')
    start = time.monotonic()
    launch = subprocess.Popen(
        ['roslaunch', '-p', str(master_port), 'yolo_store', 'demo.launch', 'data:=' + data,
         'mongodb_uri:=mongodb://127.0.0.1:%d/?directConnection=true' % db_port, 'max_frames:=%d' % frames,
         'environment:=bench', 'pipelined:=%s' % str(pipelined).lower(), 'frames_in_flight:=%d' % frames_in_flight],
        stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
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

        subs = [rospy.Subscriber('timing', StageTiming, on_timing, queue_size=1000),
                rospy.Subscriber('play_tum/done', Bool, lambda m: done.append(m.data), queue_size=1)]
        deadline = time.monotonic() + 1800
        cpu_first = None      # CPU times at the first frame: start-up is not a frame's work
        while not done and time.monotonic() < deadline and launch.poll() is None:
            if cpu_first is None and arrivals:
                cpu_first, frames_first = node_cpu(rospy.get_name()), len(arrivals)
            time.sleep(0.2)
        cpu_last, frames_last = node_cpu(rospy.get_name()), len(arrivals)
        time.sleep(1.0)
        for s in subs:
            s.unregister()
        wall = time.monotonic() - start
        memory = node_memory(rospy.get_name())
        if len(arrivals) < 2 or cpu_first is None or frames_last <= frames_first:
            sys.exit('bench_replay: no timing messages (see %s/launch.log)' % home)
        cpu = {name: 1e3 * (cpu_last[name] - cpu_first[name]) / (frames_last - frames_first)
               for name in cpu_last if name in cpu_first}
        return (len(arrivals) - 1) / (arrivals[-1] - arrivals[0]), len(arrivals), stages, wall, memory, cpu
    finally:
        stop_process_group(launch, 60)
        log.close()
        shutil.rmtree(home, ignore_errors=True)


def run_child(args, pipelined, in_flight):
    """One replay in a child process (a process holds one ROS node, of one master): its figures."""
    cmd = [sys.executable, os.path.abspath(__file__), '--data', args.data, '--frames', str(args.frames),
           '--frames-in-flight', str(in_flight), '--child', 'pipelined' if pipelined else 'serial']
    out = subprocess.run(cmd, stdout=subprocess.PIPE, text=True)
    if out.returncode != 0:
        sys.exit('bench_replay: the %s run failed (exit %d)' % (cmd[-1], out.returncode))
    return dict(line.split(': ', 1) for line in out.stdout.splitlines() if ': ' in line)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--data', default=os.path.join(REPO, '..', 'shared', 'data', 'tum_fr1_desk'))
    ap.add_argument('--frames', type=int, default=0, help='0 = the whole sequence')
    ap.add_argument('--frames-in-flight', type=int, default=0, help="0 = the player's default")
    ap.add_argument('--no-serial', action='store_true', help='only the pipelined run')
    ap.add_argument('--child', choices=('pipelined', 'serial'), help=argparse.SUPPRESS)
    args = ap.parse_args()
    args.data = os.path.abspath(args.data)
    if not os.path.isdir(args.data):
        sys.exit('bench_replay: no sequence at %s' % args.data)
    if args.child:
        import numpy as np
        fps, frames, stages, wall, memory, cpu = replay(args.data, args.frames, args.child == 'pipelined',
                                                   args.frames_in_flight)
        print('fps: %.2f' % fps)
        print('frames: %d' % frames)
        print('skipped: %d' % len(stages.get('skipped', [])))
        for name in ('parse', 'detect', 'transform', 'lift', 'store', 'total'):
            if name in stages:
                print('%s_ms_median: %.1f' % (name, float(np.median(stages[name]))))
        print('wall_s: %.1f' % wall)
        for name, own, kids in memory:
            key = name.strip('/').replace('/', '_')
            print('rss_mb_%s: %.0f' % (key, own))
            if kids:
                print('rss_mb_%s_children: %.0f' % (key, kids))
        for name, ms in sorted(cpu.items()):
            print('cpu_ms_per_frame_%s: %.1f' % (name.strip('/').replace('/', '_'), ms))
        return
    from yolo_store.node_params import PlayerParams
    in_flight = args.frames_in_flight or PlayerParams().frames_in_flight
    piped = run_child(args, True, in_flight)
    print('replay_fps_lockstep: %s' % piped['fps'])
    print('replay_frames: %s' % piped['frames'])
    print('replay_frames_in_flight: %d' % in_flight)
    print('replay_skipped: %s' % piped['skipped'])
    for name in ('parse', 'detect', 'transform', 'lift', 'store', 'total'):
        if name + '_ms_median' in piped:
            print('replay_%s_ms_median: %s' % (name, piped[name + '_ms_median']))
    print('replay_wall_s: %s' % piped['wall_s'])
    for key in sorted(k for k in piped if k.startswith('rss_mb_')):
        print('%s: %s' % (key, piped[key]))
    cpu = {k: float(v) for k, v in piped.items() if k.startswith('cpu_ms_per_frame_')}
    for key in sorted(cpu):
        print('%s: %.1f' % (key, cpu[key]))
    # Frames per second that the CPU work of a frame allows on this machine's cores, even if
    # every node's work ran in parallel all the time.
    print('cpu_ms_per_frame_all: %.1f' % sum(cpu.values()))
    print('replay_cores: %d' % os.cpu_count())
    print('replay_fps_cpu_bound: %.1f' % (os.cpu_count() * 1e3 / sum(cpu.values())))
    if not args.no_serial:
        serial = run_child(args, False, 1)
        print('replay_fps_serial: %s' % serial['fps'])
        print('replay_skipped_serial: %s' % serial['skipped'])
        print('replay_speedup_vs_serial: %.2f' % (float(piped['fps']) / float(serial['fps'])))
    sys.stdout.flush()


if __name__ == '__main__':
    if '--child' in sys.argv:
        main()
    else:
        import benchdoc
        with benchdoc.recorded('replay', 'bench_replay.py', title='Replay'):
            main()
