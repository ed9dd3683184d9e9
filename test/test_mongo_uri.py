"""URIs with credentials (no ROS): the client URI from ``mongodb_uri`` and a password from
an environment variable or a file, masking for logs, the binds a local server accepts, and
a real server started with a user."""
import os
import subprocess
import sys
from urllib.parse import quote_plus

import pymongo
import pymongo.errors
import pytest

from yolo_store.storage.mongo_uri import (CredentialsError, mask_uri, resolve, ros_client_uri, with_password,
                                  without_credentials)
from yolo_store.storage.local_server import LocalServer, bind_host, server_uri

URI = 'mongodb://yolo@127.0.0.1:62345/?directConnection=true&authSource=admin'
HARD = 'p@ss:w/rd%+ &x'


def test_mask_uri_hides_every_password_and_keeps_the_rest():
    assert mask_uri('mongodb://u:secret@h:1/?authSource=admin') == 'mongodb://u:***@h:1/?authSource=admin'
    assert mask_uri('server at mongodb://u:%s@h:1/ (refused)' % quote_plus(HARD)) == \
        'server at mongodb://u:***@h:1/ (refused)'
    # Unescaped @ and / in the password (pymongo refuses such a URI, the log must not show it).
    assert mask_uri('mongodb://u:a@b/c@h:1,h2:2/db') == 'mongodb://u:***@h:1,h2:2/db'
    assert mask_uri('a mongodb+srv://u:pw@cluster.example/ and mongodb://v:pw2@h/') == \
        'a mongodb+srv://u:***@cluster.example/ and mongodb://v:***@h/'
    for plain in ('mongodb://h:1/?directConnection=true', URI, 'no uri here', ''):
        assert mask_uri(plain) == plain
    assert mask_uri(ValueError('bad mongodb://u:pw@h/')) == 'bad mongodb://u:***@h/'


def test_password_goes_in_percent_encoded_and_out_again():
    uri = with_password(URI, HARD)
    assert uri == 'mongodb://yolo:%s@127.0.0.1:62345/?directConnection=true&authSource=admin' % quote_plus(HARD)
    assert pymongo.uri_parser.parse_uri(uri)['password'] == HARD
    assert with_password('mongodb://yolo:@h:1/', 'x') == 'mongodb://yolo:x@h:1/'
    assert without_credentials(uri) == 'mongodb://127.0.0.1:62345/?directConnection=true&authSource=admin'
    with pytest.raises(CredentialsError, match='names no user'):
        with_password('mongodb://h:1/', 'x')


def test_resolve_takes_the_password_from_the_file_or_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv('T_PW', HARD)
    creds = resolve(URI, 'T_PW')
    assert (creds.user, creds.password, creds.source, creds.hosts) == ('yolo', HARD, 'env', [('127.0.0.1', 62345)])
    assert creds.masked_uri == 'mongodb://yolo:***@127.0.0.1:62345/?directConnection=true&authSource=admin'
    assert creds.warnings == []
    f = tmp_path / 'pw'
    f.write_text('from-file\n')
    f.chmod(0o600)
    creds = resolve(URI, 'T_PW', str(f))       # the file wins
    assert (creds.password, creds.source, creds.warnings) == ('from-file', 'file', [])
    f.write_text('crlf\r\n')
    f.chmod(0o644)
    creds = resolve(URI, '', str(f))
    assert creds.password == 'crlf' and 'can be read by other users (mode 644)' in creds.warnings[0]
    # No user: no password needed, the URI as it is.
    assert resolve('mongodb://127.0.0.1:1/', 'T_PW').client_uri == 'mongodb://127.0.0.1:1/'
    # A password written into the URI works, with a warning.
    creds = resolve('mongodb://yolo:inline@h:1/', 'T_PW')
    assert creds.password == 'inline' and 'visible on the parameter server' in creds.warnings[0]


@pytest.mark.parametrize('uri, env, path, message', [
    (URI, 'T_UNSET', '', 'names the user "yolo" but there is no password: the environment variable T_UNSET '
                         '(named by ~mongodb_password_env) is not set'),
    (URI, 'T_EMPTY', '', 'the environment variable T_EMPTY (named by ~mongodb_password_env) is empty'),
    (URI, '', '', 'no password source: set ~mongodb_password_env'),
    (URI, '', '{tmp}/missing', 'cannot read the password file {tmp}/missing (~mongodb_password_file): '
                               'No such file or directory'),
    (URI, '', '{tmp}/empty', 'the password file {tmp}/empty (~mongodb_password_file) is empty'),
    ('mongodb://h:1/', '', '{tmp}/empty', '~mongodb_password_file is set ({tmp}/empty) but mongodb_uri '
                                          'mongodb://h:1/ names no user'),
    ('mongodb://u:p@h:1:2/', '', '', 'mongodb_uri mongodb://u:***@h:1:2/ is not a MongoDB URI'),
    ('http://h/', '', '', 'mongodb_uri http://h/ is not a MongoDB URI'),
])
def test_bad_credentials_are_named(tmp_path, monkeypatch, uri, env, path, message):
    monkeypatch.delenv('T_UNSET', raising=False)
    monkeypatch.setenv('T_EMPTY', '')
    (tmp_path / 'empty').write_text('\n')
    with pytest.raises(CredentialsError) as e:
        resolve(uri, env, path.format(tmp=tmp_path))
    assert message.format(tmp=tmp_path) in str(e.value)
    assert 'p@' not in str(e.value)


def test_ros_client_uri_logs_the_problem_and_connects_without_credentials(monkeypatch):
    params = {'~mongodb_uri': URI, '~mongodb_password_env': 'T_UNSET'}
    monkeypatch.delenv('T_UNSET', raising=False)
    errors, warnings = [], []
    uri = ros_client_uri(get_param=lambda k, d=None: params.get(k, d), logerr=errors.append,
                         logwarn=warnings.append)
    assert uri == 'mongodb://127.0.0.1:62345/?directConnection=true&authSource=admin'
    assert len(errors) == 1 and 'T_UNSET' in errors[0] and 'connecting without authentication' in errors[0]
    monkeypatch.setenv('T_UNSET', HARD)
    errors[:] = []
    uri = ros_client_uri(get_param=lambda k, d=None: params.get(k, d), logerr=errors.append,
                         logwarn=warnings.append)
    assert uri == with_password(URI, HARD) and errors == [] and warnings == []


def test_bind_host_refuses_reachable_addresses_without_authentication():
    for host in ('127.0.0.1', '127.0.0.5', '::1'):
        assert bind_host(host, auth=False) == host
    assert bind_host('localhost', auth=False) == '127.0.0.1'
    for host in ('0.0.0.0', '::'):
        with pytest.raises(ValueError, match='host "%s" would let other machines reach the local server, '
                                             'which runs without authentication' % host):
            bind_host(host, auth=False)
        assert bind_host(host, auth=True) == host
    for host in ('hsrb.local', '192.0.2.7'):     # a name, an address of no interface here
        with pytest.raises(ValueError, match='is not'):
            bind_host(host, auth=True)
    assert server_uri('::1', 5) == 'mongodb://[::1]:5/?directConnection=true'
    assert server_uri('127.0.0.1', 5, 'u s') == 'mongodb://u+s@127.0.0.1:5/?directConnection=true&authSource=admin'


@pytest.mark.db      # a LocalServer of its own
def test_local_server_with_a_user_creates_it_once_and_follows_a_new_password(tmp_path):
    server = LocalServer(data_dir=str(tmp_path / 'db'), user='yolo', password=HARD)
    try:
        server.start()
        assert server.masked_uri == ('mongodb://yolo:***@127.0.0.1:%d/?directConnection=true&authSource=admin'
                                     % server.port)
        client = pymongo.MongoClient(server.client_uri, serverSelectionTimeoutMS=10000)
        client.message_store.t.insert_one({'k': 1})
        client.message_store.t.create_index('k')
        client.close()
        plain = pymongo.MongoClient(server.uri, serverSelectionTimeoutMS=10000)
        with pytest.raises(pymongo.errors.OperationFailure, match='requires authentication'):
            plain.message_store.t.find_one()
        plain.close()
        with open(server.log_path, 'rb') as f:
            assert HARD.encode() not in f.read()

        server.stop()
        server.start()     # the user is stored: one start, no provisioning server
        server.stop()
        server = LocalServer(data_dir=str(tmp_path / 'db'), port=server.port, user='yolo', password='new one')
        server.start()     # refused, so the password is set again
        client = pymongo.MongoClient(server.client_uri, serverSelectionTimeoutMS=10000)
        assert client.message_store.t.find_one({'k': 1}) is not None
        client.close()
        old = pymongo.MongoClient(with_password(server_uri('127.0.0.1', server.port, 'yolo'), HARD),
                                  serverSelectionTimeoutMS=10000)
        with pytest.raises(pymongo.errors.OperationFailure) as e:
            old.message_store.t.find_one()
        assert e.value.code == 18
        old.close()
    finally:
        server.cleanup()
    with pytest.raises(ValueError, match='both a user and a password'):
        LocalServer(data_dir=str(tmp_path / 'db2'), user='yolo')


@pytest.mark.db      # a LocalServer in a subprocess
def test_the_server_process_dies_with_the_process_that_started_it(tmp_path):
    """kill -9 of the starting process: the server gets SIGKILL (PR_SET_PDEATHSIG)."""
    code = ('import sys, time; from yolo_store.storage.local_server import LocalServer\n'
            's = LocalServer(data_dir=sys.argv[1]).start()\n'
            'print(s.proc.pid, flush=True); time.sleep(120)\n')
    starter = subprocess.Popen([sys.executable, '-c', code, str(tmp_path / 'db')], stdout=subprocess.PIPE,
                               env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path)))
    try:
        pid = int(starter.stdout.readline())
        with open('/proc/%d/cmdline' % pid, 'rb') as f:
            assert str(tmp_path / 'db').encode() in f.read()
        starter.kill()
        starter.wait()
        from roslaunch_rig import wait_gone
        assert wait_gone(pid, 10), 'server pid %d outlived its starter' % pid
    finally:
        if starter.poll() is None:
            starter.kill()
            starter.wait()


@pytest.mark.db      # a LocalServer of its own
def test_a_server_started_from_a_short_lived_thread_outlives_the_thread(tmp_path):
    """The death signal follows the process, not the thread that called start()."""
    import threading
    import time
    from yolo_store.storage.local_server import wait_ready
    server = LocalServer(data_dir=str(tmp_path / 'db'))
    try:
        t = threading.Thread(target=server.start)
        t.start()
        t.join(60)
        time.sleep(1.0)
        assert server.running()
        wait_ready(server.uri, 5)
    finally:
        server.cleanup()
