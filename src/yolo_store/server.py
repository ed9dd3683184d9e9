"""Start and stop a local MongoDB-protocol server (no rospy).

On a robot a real ``mongod`` (or mongodb_store's server) usually runs and this
package only connects to it.  For a laptop, the demo and the tests this module
starts one itself: ``mongod`` when it is on PATH, otherwise SecantusDB, a
MongoDB-wire-protocol server on WiredTiger that installs from PyPI.
"""
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time

import pymongo
import pymongo.errors


def free_port(host='127.0.0.1'):
    """A TCP port that is free right now on ``host``."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def server_uri(host, port):
    return 'mongodb://%s:%d/?directConnection=true' % (host, port)


def server_command(data_dir, host, port, engine='auto'):
    """The command line that serves ``data_dir`` on ``host:port``.

    ``engine`` is ``mongod``, ``secantus`` or ``auto`` (mongod if on PATH).
    """
    mongod = shutil.which('mongod')
    if engine == 'mongod' or (engine == 'auto' and mongod):
        if not mongod:
            raise RuntimeError('engine "mongod" requested but no mongod on PATH')
        return [mongod, '--dbpath', data_dir, '--bind_ip', host, '--port', str(port), '--quiet']
    secantus = shutil.which('secantusd-py')
    if not secantus:
        raise RuntimeError('no MongoDB server found: neither mongod nor secantusd-py is on PATH '
                           '(run `make setup` and `source .build/setup.bash`)')
    # An explicit empty config stops SecantusDB from reading ./, ~/.secantus or /etc configs;
    # --sync-on-commit makes every acknowledged write survive a kill -9.
    config = os.path.join(data_dir, 'secantusd.empty.toml')
    if not os.path.exists(config):
        open(config, 'w').close()
    return [secantus, '--config', config, '--host', host, '--port', str(port),
            '--storage-path', os.path.join(data_dir, 'wiredtiger'),
            '--log-level', 'WARNING', '--sync-on-commit']


def wait_ready(uri, timeout=30.0, proc=None):
    """Block until a server answers ``ping`` at ``uri``; raise TimeoutError otherwise."""
    deadline = time.monotonic() + timeout
    last = None
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError('database server exited with code %s before answering' % proc.returncode)
        try:
            client = pymongo.MongoClient(uri, serverSelectionTimeoutMS=500, connectTimeoutMS=500)
            try:
                client.admin.command('ping')
                return
            finally:
                client.close()
        except pymongo.errors.PyMongoError as e:
            last = e
            time.sleep(0.1)
    raise TimeoutError('database server at %s not ready after %.0f s: %s' % (uri, timeout, last))


class LocalServer:
    """A MongoDB-protocol server process serving one data directory.

    One server per data directory: a second one on the same directory fails.
    """

    def __init__(self, data_dir=None, host='127.0.0.1', port=None, engine='auto', log_path=None):
        self._tmp = None
        if data_dir is None:
            self._tmp = tempfile.mkdtemp(prefix='yolo_store_db_')
            data_dir = self._tmp
        self.data_dir = os.path.abspath(os.path.expanduser(data_dir))
        os.makedirs(self.data_dir, exist_ok=True)
        self.host = host
        self.port = port or free_port(host)
        self.engine = engine
        self.log_path = log_path or os.path.join(self.data_dir, 'server.log')
        self.proc = None

    @property
    def uri(self):
        return server_uri(self.host, self.port)

    def start(self, timeout=30.0):
        if self.proc is not None and self.proc.poll() is None:
            return self
        cmd = server_command(self.data_dir, self.host, self.port, self.engine)
        log = open(self.log_path, 'ab')
        # Own process group, so a terminal Ctrl-C reaches it only through stop().
        self.proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True)
        log.close()
        try:
            wait_ready(self.uri, timeout, self.proc)
        except Exception:
            self.kill()
            raise
        return self

    def running(self):
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout=20.0):
        """SIGTERM (clean checkpoint), then SIGKILL after ``timeout``."""
        if not self.running():
            return
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.kill()

    def kill(self):
        """SIGKILL: a crash, as a power cut would be."""
        if self.running():
            self.proc.kill()
            self.proc.wait()

    def restart(self, timeout=30.0):
        self.stop()
        return self.start(timeout)

    def cleanup(self):
        self.stop()
        if self._tmp:
            shutil.rmtree(self._tmp, ignore_errors=True)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.cleanup()
