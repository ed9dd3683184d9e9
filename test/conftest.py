"""Shared pytest fixtures: a real ROS master on a free port, the test process as a
rospy node, node processes started with rosrun, and a real MongoDB-protocol server.

Every test session gets its own master, ROS_HOME and ROS_LOG_DIR, so tests never
touch a user's ~/.ros or a running robot.

Test tiers
----------
Every test carries exactly one of four markers (``pytest -m unit`` etc.; registered in
pytest.ini), from the lowest to the highest tier:

``unit``  no ROS master, no database server, no node process: plain Python (subprocesses
          only of tools that need neither, e.g. ``rosmsg show``).  ``make test-unit`` runs
          those not also marked ``slow`` (more than about 5 s each), in under a minute.
``db``    a real database server (the ``mongo_server`` fixture or a ``LocalServer`` of its
          own), no ROS master.  ``make test-db``.
``ros``   the session's roscore (``ros_master``, also through ``rospy_node`` and
          ``start_node``): rospy in this process, nodes started as rosrun starts them.
          ``make test-ros``.
``e2e``   what a user starts: a launch file (roslaunch, rostest), ``tools/demo.sh``, or the
          whole pipeline (pipeline_rig.Pipeline).  ``make test-e2e``.

The rule (``pytest_collection_modifyitems`` below): a test's tier is the highest of what
its fixtures imply (``ros_master`` -> ros, ``mongo_server`` -> db, neither -> unit) and an
explicit tier marker on the test or its module.  Fixtures cannot see a server, roslaunch or
demo.sh that a test starts itself, so such tests are marked explicitly (``@pytest.mark.db``,
``pytestmark = pytest.mark.e2e``).  An explicit marker may only raise the tier: one below
what the fixtures imply, or two tier markers on one test, stop the collection.

The unit tier is checked, not trusted (test_tiers.py shows it): while a ``unit`` test runs,
a network connection from the test or a thread it starts (to a master, a database, a node)
fails it, also when the test catches the failure, and ROS_MASTER_URI names a closed port
for its subprocesses.  A test that starts a server in a subprocess is not seen: mark it.
"""
import os
import signal
import subprocess
import sys
import time

import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from helpers import stop_process_group  # noqa: E402
from yolo_store.storage.local_server import LocalServer, free_port  # noqa: E402

TIERS = ('unit', 'db', 'ros', 'e2e')        # lowest first
DB_FIXTURES = {'mongo_server'}
ROS_FIXTURES = {'ros_master'}               # rospy_node and start_node use it


def _tier_of(item):
    """The tier of one test: see "Test tiers" above."""
    names = set(item.fixturenames)          # the closure: indirect fixtures included
    implied = 'ros' if names & ROS_FIXTURES else 'db' if names & DB_FIXTURES else 'unit'
    explicit = list(dict.fromkeys(m.name for m in item.iter_markers() if m.name in TIERS))
    if len(explicit) > 1:
        raise pytest.UsageError('%s has two tier markers: %s' % (item.nodeid, ', '.join(explicit)))
    if explicit and TIERS.index(explicit[0]) < TIERS.index(implied):
        raise pytest.UsageError('%s is marked %s but its fixtures make it %s (%s); remove the marker'
                                % (item.nodeid, explicit[0], implied,
                                   ', '.join(sorted(names & (ROS_FIXTURES | DB_FIXTURES)))))
    return explicit[0] if explicit else implied


@pytest.hookimpl(tryfirst=True)             # before -m deselects by marker
def pytest_collection_modifyitems(config, items):
    for item in items:
        tier = _tier_of(item)
        if not item.get_closest_marker(tier):
            item.add_marker(tier)


@pytest.fixture(autouse=True)
def _unit_tests_stay_offline(request, monkeypatch):
    """A ``unit`` test that connects to anything over the network (a master, a database, a
    node) fails, naming the tiers; so do threads it starts.  Threads left by earlier db or ros
    tests of the session (rospy, pymongo) are not the test's and go on undisturbed.  Its
    subprocesses get a ROS_MASTER_URI that names a closed port."""
    if not request.node.get_closest_marker('unit'):
        yield
        return
    import socket
    import threading
    monkeypatch.setenv('ROS_MASTER_URI', 'http://127.0.0.1:%d' % free_port())
    ours = {threading.current_thread()}
    attempts = []

    def start(thread, _start=threading.Thread.start):
        if threading.current_thread() in ours:
            ours.add(thread)
        return _start(thread)

    def guard(connect):
        def guarded(sock, address, *args):
            if sock.family in (socket.AF_INET, socket.AF_INET6) and threading.current_thread() in ours:
                attempts.append(address)
                pytest.fail('a unit test connected to %r: a master, a database or a node make it a db, '
                            'ros or e2e test (see "Test tiers" in conftest.py)' % (address,))
            return connect(sock, address, *args)
        return guarded

    monkeypatch.setattr(threading.Thread, 'start', start)
    monkeypatch.setattr(socket.socket, 'connect', guard(socket.socket.connect))
    monkeypatch.setattr(socket.socket, 'connect_ex', guard(socket.socket.connect_ex))
    yield
    if attempts:       # also when the code under test caught the failure
        pytest.fail('unit test %s connected to %s; give it the db, ros or e2e marker '
                    '(see "Test tiers" in conftest.py)' % (request.node.nodeid, attempts), pytrace=False)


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
    stop_process_group(proc, 10)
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
        if self.proc is not None:
            stop_process_group(self.proc, timeout)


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
