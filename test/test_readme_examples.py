"""The README's ``pom_query`` examples print what their comments say, asked of the map that
``make demo`` leaves (the whole fr1/desk sequence), through ``launch/yolo_store.launch`` as a
user runs it.  A comment is the start of the output, ``...`` standing for any text."""
import os
import re
import subprocess
import time

import pytest

from helpers import REPO, shared_data
from roslaunch_rig import DatabaseLaunch
from yolo_store.storage.local_server import free_port

README = os.path.join(REPO, 'README.md')
COMMAND = 'rosrun yolo_store pom_query'


def readme_examples():
    """[(the command line, its expected output as a regular expression)] of the README:
    each ``rosrun yolo_store pom_query`` line whose next line is a comment."""
    with open(README) as f:
        lines = f.read().splitlines()
    examples = []
    for line, comment in zip(lines, lines[1:]):
        if line.startswith(COMMAND) and comment.startswith('# '):
            pattern = '.*'.join(re.escape(part) for part in re.split(r'\s*\.\.\.', comment[2:]))
            examples.append((line.split('#')[0].strip(), pattern))
    return examples


@pytest.mark.unit
def test_the_readme_has_query_examples_with_their_output():
    examples = readme_examples()
    assert len(examples) >= 3, examples
    for command, pattern in examples:
        assert command.startswith(COMMAND) and re.compile(pattern), (command, pattern)


@pytest.mark.e2e     # tools/demo.sh on the whole sequence, then launch/yolo_store.launch
def test_the_readme_query_examples_print_what_their_comments_say(rospy_node, tmp_path):
    out = tmp_path / 'demo_out'
    env = dict(os.environ, DEMO_OUT=str(out), FRESH='1', DEMO_RVIZ='off')
    env.pop('DISPLAY', None)
    env.pop('MAX_FRAMES', None)
    r = subprocess.run(['bash', os.path.join(REPO, 'tools', 'demo.sh'), shared_data('tum_fr1_desk')],
                       env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert 'sequence done: 573 frames' in r.stdout, r.stdout[-3000:]

    # As the README's quick start: the launch file on the demo's ROS home (its database of
    # environment "demo"), without a detector (no camera here).
    ros_home = str(out / 'ros_home')
    args = dict(environment='demo', detector='false',
                mongodb_uri='mongodb://127.0.0.1:%d/?directConnection=true' % free_port())
    launch = DatabaseLaunch.groups(tmp_path, 'readme', {'readme': (args, None)}, env={'ROS_HOME': ros_home})
    try:
        assert launch.wait_for_service(rospy_node, '/readme/object_map/get_objects', 120), launch.log()[-6000:]
        query_env = dict(os.environ, ROS_NAMESPACE='/readme', ROS_HOME=ros_home)
        failures = []
        for command, pattern in readme_examples():
            for _ in range(60):       # the services say "map not loaded yet" until it is
                q = subprocess.run(command, shell=True, env=query_env, capture_output=True, text=True, timeout=60)
                printed = q.stdout + q.stderr
                if 'not loaded yet' not in printed:
                    break
                time.sleep(1.0)
            if not re.match(pattern, printed, re.DOTALL):
                failures.append('%s\n  printed: %s\n  README: %s' % (command, printed.strip()[:600], pattern))
        assert not failures, '\n'.join(failures)
    finally:
        launch.stop()
