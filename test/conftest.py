"""Shared pytest fixtures: a real ROS master on a free port, the test process as a
rospy node, node processes started with rosrun, and a real MongoDB-protocol server.

Every test session gets its own master, ROS_HOME and ROS_LOG_DIR, so tests never
touch a user's ~/.ros or a running robot.
"""
import os
import signal
import subprocess
import sys
import time

import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from yolo_store.server import LocalServer, free_port  # noqa: E402


@pytest.fixture(scope='session')
def ros_home(tmp_path_factory):
    return str(tmp_path_factory.mktemp('ros_home'))


@pytest.fixture(scope='session')
def ros_master(ros_home):
    """A roscore on a free port; the environment of this process points at it."""
    port = free_port()
    uri = 'http://localhost:%d' % port
    os.environ.update(ROS_MASTER_URI=uri, ROS_HOSTNAME='localhost', ROS_HOME=ros_home,
                      ROS_LOG_DIR=os.path.join(ros_home, 'log'))
    os.environ.pop('ROS_IP', None)
    log = open(os.path.join(ros_home, 'roscore.log'), 'wb')
    proc = subprocess.Popen(['roscore', '-p', str(port)], stdout=log, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, start_new_session=True)
    import rosgraph
    deadline = time.monotonic() + 30
    while not rosgraph.is_master_online(uri):
        if proc.poll() is not None or time.monotonic() > deadline:
            pytest.fail('roscore did not start, see %s' % log.name)
        time.sleep(0.1)
    yield uri
    os.killpg(proc.pid, signal.SIGINT)
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
    log.close()


@pytest.fixture(scope='session')
def rospy_node(ros_master):
    """This test process as a rospy node (rospy allows one init per process)."""
    import rospy
    rospy.init_node('pytest', anonymous=True, disable_signals=True)
    return rospy


class NodeProcess:
    """A node started with ``rosrun yolo_store <script>``."""

    def __init__(self, script, name, args, params, remaps, log_dir, env=None):
        self.script, self.name = script, name
        cmd = [_node_executable(script), '__name:=' + name]
        for k, v in (params or {}).items():
            cmd.append('_%s:=%s' % (k, _param_str(v)))
        for k, v in (remaps or {}).items():
            cmd.append('%s:=%s' % (k, v))
        cmd += list(args or [])
        self.cmd = cmd
        self.log_path = os.path.join(log_dir, '%s.log' % name.strip('/').replace('/', '_'))
        self._env = dict(os.environ, PYTHONUNBUFFERED='1', **(env or {}))
        self.proc = None
        self.start()

    def start(self):
        log = open(self.log_path, 'ab')
        self.proc = subprocess.Popen(self.cmd, stdout=log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, env=self._env, start_new_session=True)
        log.close()
        return self

    def running(self):
        return self.proc is not None and self.proc.poll() is None

    def log(self):
        with open(self.log_path, errors='replace') as f:
            return f.read()

    def kill9(self):
        if self.running():
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()

    def stop(self, timeout=10):
        if not self.running():
            return
        os.killpg(self.proc.pid, signal.SIGINT)
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.kill9()


def _node_executable(script):
    """The devel-space wrapper of ``script`` (what ``rosrun yolo_store <script>`` means).

    rosrun itself would also find the source copy in scripts/ and ask which to run.
    """
    from catkin.find_in_workspaces import find_in_workspaces
    found = find_in_workspaces(['libexec'], project='yolo_store', path=script, first_match_only=True)
    if not found:
        pytest.fail('no executable %s in the yolo_store workspace (run `make setup`)' % script)
    return found[0]


def _param_str(v):
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, (list, dict)):
        import yaml
        return yaml.safe_dump(v, default_flow_style=True, width=float('inf')).strip()
    return str(v)


@pytest.fixture
def start_node(rospy_node, tmp_path):
    """``start_node(script, name=..., params={...}, remaps={...})`` → NodeProcess.

    Nodes are stopped at the end of the test; their logs are printed when it fails.
    """
    nodes = []

    def start(script, name=None, args=None, params=None, remaps=None, env=None):
        name = name or '%s_%d' % (script, len(nodes))
        node = NodeProcess(script, name, args, params, remaps, str(tmp_path), env)
        nodes.append(node)
        return node

    yield start
    for node in nodes:
        node.stop()
    for node in nodes:
        sys.stdout.write('---- log of %s ----\n%s\n' % (node.name, node.log()[-4000:]))


@pytest.fixture
def mongo_server(tmp_path):
    """A real MongoDB-protocol server on a free port with its data in a temp dir."""
    server = LocalServer(data_dir=str(tmp_path / 'db')).start()
    yield server
    server.cleanup()
