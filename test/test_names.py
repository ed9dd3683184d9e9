"""Every topic and service name of the package is relative (or private), so the pipeline
composes in namespaces; the only global names are /tf, /tf_static, /clock and /use_sim_time."""
import dataclasses
import glob
import os
import re

import pytest
import yaml

from helpers import REPO
from yolo_store import node_params

pytestmark = pytest.mark.unit

GLOBALS = {'/tf', '/tf_static', '/clock', '/use_sim_time'}
ROSPY_NAME = re.compile(r"rospy\.(?:Publisher|Subscriber|Service|ServiceProxy|wait_for_message|wait_for_service)"
                        r"\(\s*'([^']*)'")
NAME_KEY = re.compile(r'(_topic|_service|^wait_for)$')


def _files(*patterns):
    return sorted(p for pattern in patterns for p in glob.glob(os.path.join(REPO, pattern), recursive=True))


def test_no_absolute_name_in_the_nodes_and_tools():
    found = []
    for path in _files('src/yolo_store/**/*.py', 'tools/*.py', 'bench/*.py', 'test/pipeline_rig.py', 'test/nodes/*'):
        with open(path) as f:
            text = f.read()
        found += ['%s: %s' % (os.path.relpath(path, REPO), name) for name in ROSPY_NAME.findall(text)
                  if name.startswith('/') and name not in GLOBALS]
    assert not found, found


def test_no_absolute_name_among_the_defaults():
    found = []
    for cls, _, _ in node_params.NODES.values():
        for f in dataclasses.fields(cls):
            default = f.default if f.default is not dataclasses.MISSING else None
            if NAME_KEY.search(f.name) and isinstance(default, str) and default.startswith('/'):
                found.append('%s.%s = %s' % (cls.__name__, f.name, default))
    for path in _files('config/*.yaml'):
        with open(path) as f:
            for key, value in (yaml.safe_load(f) or {}).items():
                values = value if isinstance(value, list) else [value]
                if NAME_KEY.search(key) and any(isinstance(v, str) and v.startswith('/') for v in values):
                    found.append('%s: %s: %s' % (os.path.relpath(path, REPO), key, value))
    assert not found, found


def test_no_absolute_name_in_the_launch_files_and_the_rviz_config():
    found = []
    for path in _files('launch/*.launch', 'rviz/*.rviz', 'tools/demo.sh'):
        with open(path) as f:
            text = f.read()
        # Topic-like values: a default, a value, an RViz topic, a wait_for list.
        for name in re.findall(r'(?:default|value)="\[?(/[A-Za-z_][\w/]*)', text) + \
                re.findall(r'Topic: (/[\w/]+)', text) + re.findall(r'wait_for:="\[([^\]]*)\]', text):
            for n in (x.strip() for x in name.split(',')):
                if n.startswith('/') and n not in GLOBALS:
                    found.append('%s: %s' % (os.path.relpath(path, REPO), n))
    assert not found, found
