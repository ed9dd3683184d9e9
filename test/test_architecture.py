"""The package's layout is its architecture: every module in a subpackage that says what
it holds, no import cycle between modules, and the pure parts load neither rospy nor
OpenCV (walked with ``ast`` and checked by importing them in a clean interpreter)."""
import ast
import glob
import os
import subprocess
import sys

SRC = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'src')
SUBPACKAGES = {'nodes', 'detection', 'mapping', 'storage', 'conversions', 'evaluation', 'cli'}
TOP_LEVEL = {'__init__', 'client',          # the package itself and the map's client
             'params', 'node_params'}  # the parameter layer: the loader and the nodes' dataclasses
ROS_RUNTIME = {'rospy', 'tf2_ros', 'rosgraph', 'rosnode', 'rosservice', 'roslaunch'}
# Modules that may use ROS at run time: the nodes, the client and the command-line tools.
MAY_USE_ROS = ('yolo_store.nodes.', 'yolo_store.client', 'yolo_store.cli.')
# OpenCV only where images are decoded, drawn or resized.
MAY_USE_OPENCV = {'yolo_store.detection.detector', 'yolo_store.conversions.tum', 'yolo_store.conversions.image'}


def modules():
    """module name -> file of every module under src/yolo_store."""
    out = {}
    for path in glob.glob(os.path.join(SRC, 'yolo_store', '**', '*.py'), recursive=True):
        rel = os.path.relpath(path, SRC)[:-3].replace(os.sep, '.')
        out[rel[:-len('.__init__')] if rel.endswith('.__init__') else rel] = path
    return out


def imports(path, known):
    """(yolo_store modules, other top-level modules) that a file imports anywhere in it."""
    inner, outer = set(), set()
    for node in ast.walk(ast.parse(open(path).read(), path)):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module] + ['%s.%s' % (node.module, a.name) for a in node.names]
        else:
            continue
        for name in names:
            if name.split('.')[0] != 'yolo_store':
                outer.add(name.split('.')[0])
            elif name in known:
                inner.add(name)
    return inner, outer


def graph():
    known = modules()
    return known, {name: imports(path, known) for name, path in known.items()}


def test_every_module_lives_in_a_subpackage_that_says_what_it_holds():
    known = modules()
    loose = sorted(n for n in known if n.count('.') == 1 and n.split('.')[1] not in SUBPACKAGES | TOP_LEVEL)
    assert not loose, 'modules outside the subpackages: %s' % loose
    assert {n.split('.')[1] for n in known if n.count('.') == 2} == SUBPACKAGES
    for pkg in SUBPACKAGES:   # each says what it holds
        doc = ast.get_docstring(ast.parse(open(known['yolo_store.' + pkg]).read()))
        assert doc and len(doc) > 20, 'yolo_store/%s/__init__.py has no docstring' % pkg


def test_no_module_imports_a_module_that_imports_it_back():
    _, edges = graph()
    inner = {n: {m for m in deps if m != n} for n, (deps, _) in edges.items()}
    # A cycle is a path of imports from a module back to itself.
    cycles = []
    for start in sorted(inner):
        stack, seen = [(start, [start])], set()
        while stack:
            node, path = stack.pop()
            for nxt in sorted(inner[node]):
                if nxt == start:
                    cycles.append(' -> '.join(path + [start]))
                elif nxt not in seen:
                    seen.add(nxt)
                    stack.append((nxt, path + [nxt]))
    assert not cycles, 'import cycles:\n' + '\n'.join(sorted(set(cycles)))


def test_only_nodes_client_and_tools_use_ros_and_opencv_only_where_images_are():
    _, edges = graph()
    ros = sorted(n for n, (_, outer) in edges.items() if outer & ROS_RUNTIME and not n.startswith(MAY_USE_ROS))
    assert not ros, 'pure modules importing ROS run-time packages: %s' % ros
    cv = sorted(n for n, (_, outer) in edges.items() if 'cv2' in outer and n not in MAY_USE_OPENCV)
    assert not cv, 'modules importing OpenCV that do not need it: %s' % cv


def test_the_pure_parts_load_without_rospy_and_opencv():
    known = modules()
    pure = sorted(n for n in known if n.startswith(('yolo_store.mapping.', 'yolo_store.storage.',
                                                    'yolo_store.detection.labels', 'yolo_store.detection.models',
                                                    'yolo_store.detection.darknet', 'yolo_store.evaluation.map_quality',
                                                    'yolo_store.evaluation.timing', 'yolo_store.conversions.cloud',
                                                    'yolo_store.conversions.transforms', 'yolo_store.conversions.pcd')))
    code = ('import importlib, sys\n'
            'for name in %r:\n'
            '    importlib.import_module(name)\n'
            'print(sorted(m for m in ("rospy", "tf2_ros", "cv2") if m in sys.modules))\n' % pure)
    out = subprocess.run([sys.executable, '-c', code], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == '[]', 'importing %s loads %s' % (pure, out.stdout.strip())
    assert len(pure) >= 15
