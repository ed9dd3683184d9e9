"""Helpers for tests and benchmarks: recorded data paths, polling, stopping processes."""
import os
import signal
import subprocess
import time

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED_DATA = os.path.normpath(os.path.join(REPO, '..', 'shared', 'data'))


def shared_data(*parts):
    """Path of a file in ../shared/data; fails the test (never skips) when it is missing."""
    path = os.path.join(SHARED_DATA, *parts)
    if not os.path.exists(path):
        pytest.fail('recorded data missing: %s (expected ../shared/data beside the repo)' % path)
    return path


def wait_for(predicate, timeout=10.0, interval=0.05, what='condition'):
    """Poll ``predicate`` until it returns a truthy value; fail the test on timeout."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    pytest.fail('timed out after %.1f s waiting for %s' % (timeout, what))


def service_provider(name):
    """The URI of the node that offers service ``name`` on the master, or None."""
    import rosgraph
    try:
        return rosgraph.Master('/pytest_helpers').lookupService(name)
    except rosgraph.MasterError:     # no provider
        return None


def stop_process_group(proc, timeout=30):
    """Stop a process started with ``start_new_session=True`` and everything it started:
    SIGINT to its group (roslaunch and rospy shut down cleanly on it), SIGKILL to the group
    after ``timeout`` s; then reap it."""
    if proc.poll() is not None:
        return
    os.killpg(proc.pid, signal.SIGINT)
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
