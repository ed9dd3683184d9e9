"""launch/database.launch (or launch/yolo_store.launch, several times) through a real roslaunch
on the session's master, each in a namespace of its own, and the processes it runs, found by pid."""
import os
import subprocess
import time
import xmlrpc.client
from xml.sax.saxutils import quoteattr

import rosgraph

from helpers import stop_process_group

PIPELINES = '''<launch>
{groups}
</launch>
'''
GROUP = '''  <group ns="{ns}">
    <include file="$(find yolo_store)/launch/{launch}">
{args}
    </include>
{params}
  </group>'''


def _group(ns, launch, args, params):
    return GROUP.format(ns=ns, launch=launch, args='\n'.join(
        '      <arg name=%s value=%s/>' % (quoteattr(k), quoteattr(str(v))) for k, v in args.items()),
        params='\n'.join('    <param name=%s value=%s/>' % (quoteattr(k), quoteattr(str(v)))
                         for k, v in (params or {}).items()))


class DatabaseLaunch:
    """``roslaunch`` of database.launch inside ``<group ns=ns>``; its output in ``log_path``.
    ``params`` (name relative to the namespace -> value) are set after the include, so they
    override the included files' values."""

    def __init__(self, tmp_path, ns, args, env=None, params=None):
        self.ns = ns
        path = tmp_path / ('%s.launch' % ns)
        path.write_text(PIPELINES.format(groups=_group(ns, 'database.launch', args, params)))
        self.log_path = str(tmp_path / ('%s.roslaunch.out' % ns))
        self._run(path, env)

    def log(self):
        with open(self.log_path, errors='replace') as f:
            return f.read()

    @classmethod
    def groups(cls, tmp_path, name, groups, launch='yolo_store.launch', env=None):
        """One roslaunch of ``launch`` included once per namespace: ``groups`` is
        {ns: (args, params)} (params relative to the namespace, set after the include)."""
        self = cls.__new__(cls)
        self.ns = name
        path = tmp_path / ('%s.launch' % name)
        path.write_text(PIPELINES.format(groups='\n'.join(
            _group(ns, launch, args, params) for ns, (args, params) in groups.items())))
        self.log_path = str(tmp_path / ('%s.roslaunch.out' % name))
        self._run(path, env)
        return self

    def _run(self, path, env):
        log = open(self.log_path, 'wb')
        self.proc = subprocess.Popen(['roslaunch', '--screen', str(path)], stdout=log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, env=dict(os.environ, PYTHONUNBUFFERED='1', **(env or {})),
                                     start_new_session=True)
        log.close()

    def wait_for_service(self, rospy, name, timeout):
        """True once ``name`` is offered; False on timeout or when roslaunch exits first."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and self.proc.poll() is None:
            try:
                rospy.wait_for_service(name, 1.0)
                return True
            except rospy.ROSException:
                pass
        return False

    def node_pid(self, name):
        """pid of the node ``/<ns>/<name>`` as it answers now, or None."""
        try:
            uri = rosgraph.Master('/pytest_rig').lookupNode('/%s/%s' % (self.ns, name))
            code, _, pid = xmlrpc.client.ServerProxy(uri).getPid('/pytest_rig')
            return pid if code == 1 else None
        except Exception:
            return None

    def stop(self, timeout=40):
        stop_process_group(self.proc, timeout)


def alive(pid):
    """Whether ``pid`` runs (a zombie waiting to be reaped does not)."""
    try:
        with open('/proc/%d/stat' % pid) as f:
            return f.read().rsplit(')', 1)[1].split()[0] != 'Z'
    except (OSError, IndexError):
        return False


def processes_serving(data_dir):
    """[(pid, parent pid)] of running processes whose command line names ``data_dir``."""
    found = []
    needle = os.path.abspath(str(data_dir)).encode()
    for name in os.listdir('/proc'):
        if not name.isdigit() or int(name) == os.getpid():
            continue
        try:
            with open('/proc/%s/cmdline' % name, 'rb') as f:
                args = f.read().split(b'\0')
            with open('/proc/%s/stat' % name) as f:
                fields = f.read().rsplit(')', 1)[1].split()
        except (OSError, IndexError):
            continue
        if fields[0] != 'Z' and any(a.startswith(needle) for a in args) and b'roslaunch' not in b' '.join(args):
            found.append((int(name), int(fields[1])))
    return found


def wait_gone(pid, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not alive(pid):
            return True
        time.sleep(0.05)
    return False
