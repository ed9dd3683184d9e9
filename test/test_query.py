"""Map queries on a known map (all modes, aliases, bad input) and the pom_query command."""
import math

import pytest

from yolo_store.mapping.query import (
    QueryError, by_label, find_by_id, label_key, nearest, nearest_to, run_query, within_radius)


def doc(object_id, label, x, y, z, size=(0.1, 0.1, 0.1), removed=False, belief=1.0):
    """An object as the ``objects`` collection stores it."""
    return {'object_id': object_id, 'label': label, 'shape': 'cube',
            'position': {'x': x, 'y': y, 'z': z}, 'size': dict(zip('xyz', size)),
            'weight': 2.0, 'belief': belief, 'removed': removed}


# A kitchen: two cups, two bottles, a dining table, a sofa, a tv; one cup was removed.
MAP = [
    doc(1, 'cup', 1.0, 0.5, 0.8),
    doc(2, 'cup', 3.0, 0.0, 0.8),
    doc(3, 'bottle', 1.2, 0.5, 0.85),
    doc(4, 'bottle', 3.0, 1.0, 0.85),
    doc(5, 'diningtable', 1.5, 0.5, 0.4, size=(1.2, 0.8, 0.8)),
    doc(6, 'sofa', -1.0, 2.0, 0.4, size=(2.0, 0.9, 0.8)),
    doc(7, 'tvmonitor', -1.0, -2.0, 1.0),
    doc(8, 'cup', 1.05, 0.45, 0.8, removed=True, belief=0.02),
]
COCO = ('cup', 'bottle', 'dining table', 'couch', 'tv', 'laptop', 'potted plant', 'motorcycle')


def ids(result):
    return [o['object_id'] for o in result.objects]


def test_label_exact_and_aliases():
    assert ids(by_label(MAP, 'cup')) == [1, 2]
    assert ids(by_label(MAP, 'Cup ')) == [1, 2]
    assert ids(by_label(MAP, 'dining table')) == [5]
    assert ids(by_label(MAP, 'dining_table')) == [5]
    assert ids(by_label(MAP, 'diningtable')) == [5]
    assert ids(by_label(MAP, 'couch')) == [6]
    assert ids(by_label(MAP, 'tv')) == [7]
    assert ids(by_label(MAP, 'TV Monitor')) == [7]
    assert by_label(MAP, 'cup').distances == [0.0, 0.0]
    assert ids(by_label(MAP, 'cup', k=1)) == [1]
    assert ids(by_label(MAP, 'cup', include_removed=True)) == [1, 2, 8]


def test_alias_keys_cover_coco_and_darknet_spellings():
    pairs = [('dining table', 'diningtable'), ('tv', 'tvmonitor'), ('couch', 'sofa'),
             ('potted plant', 'pottedplant'), ('motorcycle', 'motorbike'), ('airplane', 'aeroplane')]
    for coco, darknet in pairs:
        assert label_key(coco) == label_key(darknet), (coco, darknet)
    assert label_key('cup') != label_key('bottle')


def test_known_label_absent_from_map_is_empty_unknown_label_is_an_error():
    r = by_label(MAP, 'laptop', known_labels=COCO)
    assert r.objects == [] and '0 object(s)' in r.message
    with pytest.raises(QueryError, match=r"unknown label 'cupp'.*labels in the map: bottle, cup, "
                                         r"diningtable, sofa, tvmonitor"):
        by_label(MAP, 'cupp', known_labels=COCO)
    with pytest.raises(QueryError, match='the map is empty'):
        by_label([], 'cup')
    with pytest.raises(QueryError, match='label is empty'):
        by_label(MAP, '  ')


def test_within_radius_nearest_first_with_label_filter():
    r = within_radius(MAP, (1.0, 0.5, 0.8), 0.5)
    assert ids(r) == [1, 3]
    assert r.distances == pytest.approx([0.0, math.hypot(0.2, 0.05)])
    # Table centre is 0.5 + 0.4 away in x and z: sqrt(0.25 + 0.16) = 0.640
    assert ids(within_radius(MAP, (1.0, 0.5, 0.8), 0.65)) == [1, 3, 5]
    assert ids(within_radius(MAP, (1.0, 0.5, 0.8), 0.65, label='bottle')) == [3]
    assert ids(within_radius(MAP, (1.0, 0.5, 0.8), 0.65, k=2)) == [1, 3]
    assert ids(within_radius(MAP, (1.0, 0.5, 0.8), 0.0)) == [1]   # boundary included
    assert ids(within_radius(MAP, (1.0, 0.5, 0.8), 0.1, include_removed=True)) == [1, 8]
    assert ids(within_radius(MAP, {'x': 10, 'y': 0, 'z': 0}, 1.0)) == []


def test_k_nearest_to_a_point():
    r = nearest(MAP, (3.0, 0.4, 0.8), k=2)
    assert ids(r) == [2, 4]
    assert r.distances == pytest.approx([0.4, math.hypot(0.6, 0.05)])
    assert ids(nearest(MAP, (3.0, 0.4, 0.8), k=1, label='cup')) == [2]
    assert ids(nearest(MAP, (0, 0, 0), k=100, label='cup')) == [1, 2]  # fewer than k


def test_relative_cup_nearest_to_bottle():
    r = nearest_to(MAP, 'cup', 'bottle')
    assert ids(r) == [1] and r.distances == pytest.approx([math.hypot(0.2, 0.05)])
    r = nearest_to(MAP, 'cup', 'bottle', k=2)
    # cup 2's closest bottle is bottle 4 at 1.0 m (not bottle 3 at 1.8 m)
    assert ids(r) == [1, 2] and r.distances[1] == pytest.approx(math.hypot(1.0, 0.05))
    # An object is never its own reference: the cup nearest to another cup.
    r = nearest_to(MAP, 'cup', 'cup', k=2)
    assert ids(r) == [1, 2] and r.distances == pytest.approx([2.0615528, 2.0615528])
    assert nearest_to(MAP, 'cup', 'laptop', known_labels=COCO).message == 'no laptop in the map to measure from'
    assert ids(nearest_to(MAP, 'bottle', 'couch')) == [3]


def test_bad_input_gives_clear_errors():
    cases = [
        (dict(mode='radius', point=(1, 2, 3), radius=-0.5), 'radius must be finite and >= 0 m, got -0.5'),
        (dict(mode='radius', point=(1, 2, 3), radius=math.inf), 'radius must be finite'),
        (dict(mode='radius', point=(math.nan, 0, 0), radius=1), r'point must be finite, got \(nan, 0, 0\)'),
        (dict(mode='nearest', point=(1, 2), k=1), 'point must be three numbers'),
        (dict(mode='nearest', point=None, k=1), 'point must be three numbers'),
        (dict(mode='nearest', point=(1, 2, 3), k=0), 'k must be at least 1'),
        (dict(mode='relative', label='cup', reference_label='bottle', k=0), 'k must be at least 1'),
        (dict(mode='relative', label='cup', reference_label='bootle', k=1), "unknown reference label 'bootle'"),
        (dict(mode='label', label='unicorn'), "unknown label 'unicorn'"),
        (dict(mode='nearest', point=(0, 0, 0), k=1, label='unicorn'), "unknown label 'unicorn'"),
        (dict(mode='teleport'), "unknown query mode 'teleport' \\(modes: label, radius, nearest, relative\\)"),
    ]
    for kwargs, message in cases:
        with pytest.raises(QueryError, match=message):
            run_query(MAP, **kwargs)


def test_run_query_dispatches_like_the_service():
    assert ids(run_query(MAP, 'label', label='bottle')) == [3, 4]
    assert ids(run_query(MAP, 'radius', point=(1.0, 0.5, 0.8), radius=0.5)) == [1, 3]
    assert ids(run_query(MAP, 'nearest', point=(3.0, 0.4, 0.8), k=1)) == [2]
    assert ids(run_query(MAP, 'relative', label='cup', reference_label='bottle', k=1)) == [1]


def test_find_by_id():
    assert find_by_id(MAP, 3)['label'] == 'bottle'
    with pytest.raises(QueryError, match=r'no object with id 8 in the map \(ids: 1, 2, 3, 4, 5, 6, 7\)'):
        find_by_id(MAP, 8)
    assert find_by_id(MAP, 8, include_removed=True)['removed'] is True


def test_queries_on_fused_objects():
    """The map node's in-memory objects (fusion.FusedObject) work as they are."""
    from yolo_store.mapping.fusion import Box, FusedMap
    fused = FusedMap()
    fused.update_boxes(1, [Box((1.0, 0.5, 0.8), (0.08, 0.08, 0.1), 'cup', 0.9, 1),
                           Box((1.3, 0.5, 0.85), (0.07, 0.07, 0.25), 'bottle', 0.8, 1),
                           Box((2.0, 0.0, 0.4), (1.2, 0.8, 0.8), 'diningtable', 0.7, 1)])
    fused.update_boxes(2, [Box((1.02, 0.5, 0.8), (0.08, 0.08, 0.1), 'cup', 0.9, 2)])
    objs = fused.objects()
    assert len(objs) == 3
    r = nearest_to(objs, 'cup', 'bottle')
    assert [o.label for o in r.objects] == ['cup']
    assert r.distances == pytest.approx([math.hypot(0.29, 0.05)])  # merged cup at x = 1.01
    assert [o.label for o in by_label(objs, 'dining table').objects] == ['diningtable']


# ---------------------------------------------------------------------------
# pom_query command
# ---------------------------------------------------------------------------

def cli_fields(*argv):
    from yolo_store.cli.pom_query import parser, request_fields
    return request_fields(parser().parse_args(list(argv)))


def test_cli_arguments_become_requests():
    f = cli_fields('cup')
    assert (f['mode'], f['label'], f['k']) == ('label', 'cup', 0)
    f = cli_fields('--near', '1.0', '0.5', '0.8', '--radius', '0.5')
    assert (f['mode'], f['point'], f['radius'], f['label'], f['k']) == ('radius', (1.0, 0.5, 0.8), 0.5, '', 0)
    f = cli_fields('--near', '1', '2', '3', '--k', '3', 'cup')
    assert (f['mode'], f['k'], f['label']) == ('nearest', 3, 'cup')
    f = cli_fields('--nearest', 'cup', '--to', 'bottle')
    assert (f['mode'], f['label'], f['reference_label'], f['k']) == ('relative', 'cup', 'bottle', 1)
    assert cli_fields('--nearest', 'cup', '--to', 'bottle', '--k', '2')['k'] == 2


def test_cli_bad_arguments(capsys):
    from yolo_store.cli.pom_query import run
    for argv, message in [([], 'nothing to ask'), (['--to', 'bottle'], '--to needs --nearest'),
                          (['--nearest', 'cup'], 'needs --to LABEL'),
                          (['--radius', '1'], '--radius needs --near'),
                          (['--near', '1', 'nan', '0'], 'three finite numbers'),
                          (['cup', '--k', '-1'], '--k must be >= 0')]:
        assert run(argv) == 2, argv
        assert message in capsys.readouterr().err


def test_cli_table_of_map_objects():
    import rospy
    from yolo_store.msg import MapObject
    from yolo_store.cli.pom_query import format_table
    o = MapObject(id=12, label='cup', shape='cylinder', weight=3.0, belief=0.875, times_seen=4)
    o.position.x, o.position.y, o.position.z = 1.0, 0.5, 0.8
    o.size.x, o.size.y, o.size.z = 0.08, 0.08, 0.1
    o.first_seen, o.last_seen = rospy.Time(1700000000), rospy.Time(1700000060, 500000000)
    lines = format_table([o], [0.25]).splitlines()
    assert lines[0].split()[:3] == ['id', 'label', 'x'] and lines[0].endswith('dist (m)')
    row = lines[2].split()
    assert row[:9] == ['12', 'cup', '1.000', '0.500', '0.800', '0.08x0.08x0.10', 'cylinder', '3.0', '0.875']
    assert '2023-11-14 22:13:20' in lines[2] and '2023-11-14 22:14:20' in lines[2]
    assert row[-1] == '0.250'
    assert 'dist' not in format_table([o], [0.0]).splitlines()[0]


def test_cli_says_when_the_service_is_not_there(ros_master, capsys):
    from yolo_store.cli.pom_query import run
    assert run(['cup', '--timeout', '0.5', '--node', '/no_map_here']) == 3
    err = capsys.readouterr().err
    assert 'service /no_map_here/query_objects is not available' in err
    assert 'object_map node' in err
