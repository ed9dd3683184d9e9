"""The test tiers of conftest.py are checked, not trusted: an inner pytest run with this
directory's conftest.py shows that a ``unit`` test that reaches a server fails (also when it
catches the error) while a ``db`` test may, that a unit test's subprocesses find no master,
and that a marker below what the fixtures imply stops the collection."""
import os
import shutil
import subprocess
import sys

from helpers import REPO

INNER = '''
import socket
import subprocess
import sys

import pytest


@pytest.fixture
def listener():
    s = socket.socket()
    s.bind(('127.0.0.1', 0))
    s.listen()
    yield s.getsockname()
    s.close()


def test_offline_unit_passes():
    assert True


def test_unit_connecting_fails(listener):
    socket.create_connection(listener, 2).close()


def test_unit_catching_the_refusal_fails_all_the_same(listener):
    try:
        socket.create_connection(listener, 2).close()
    except BaseException:
        pass


def test_unit_connecting_from_its_own_thread_fails(listener):
    import threading
    t = threading.Thread(target=lambda: socket.create_connection(listener, 2).close())
    t.start()
    t.join()


@pytest.mark.db
def test_db_may_connect(listener):
    socket.create_connection(listener, 2).close()


def test_unit_subprocesses_find_no_master():
    code = 'import rosgraph; print(rosgraph.is_master_online())'
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60).stdout
    assert out.strip() == 'False'
'''

MISMARKED = '''
import pytest


@pytest.mark.unit
def test_marked_unit_but_uses_the_database(mongo_server):
    pass
'''


def inner_pytest(tmp_path, text, *args):
    for name in ('conftest.py', 'helpers.py'):      # conftest.py imports helpers
        shutil.copy(os.path.join(REPO, 'test', name), str(tmp_path / name))
    shutil.copy(os.path.join(REPO, 'pytest.ini'), str(tmp_path / 'pytest.ini'))
    (tmp_path / 'test_inner.py').write_text(text)
    return subprocess.run([sys.executable, '-m', 'pytest', '-q', '-p', 'no:cacheprovider', '-rA', 'test_inner.py']
                          + list(args), cwd=str(tmp_path), capture_output=True, text=True, timeout=120)


def test_a_unit_test_that_reaches_a_server_fails(tmp_path):
    r = inner_pytest(tmp_path, INNER)
    out = r.stdout + r.stderr
    assert r.returncode == 1, out
    for name in ('test_offline_unit_passes', 'test_db_may_connect', 'test_unit_subprocesses_find_no_master'):
        assert 'PASSED test_inner.py::%s' % name in out, out
    assert 'FAILED test_inner.py::test_unit_connecting_fails' in out, out
    # A refusal the test catches still fails it, at teardown.
    assert 'ERROR test_inner.py::test_unit_catching_the_refusal_fails_all_the_same' in out, out
    assert 'ERROR test_inner.py::test_unit_connecting_from_its_own_thread_fails' in out, out
    assert 'give it the db, ros or e2e marker' in out, out


def test_a_marker_below_the_fixtures_tier_stops_the_collection(tmp_path):
    r = inner_pytest(tmp_path, MISMARKED, '--collect-only')
    out = r.stdout + r.stderr
    assert r.returncode != 0, out
    assert 'is marked unit but its fixtures make it db (mongo_server)' in out, out
