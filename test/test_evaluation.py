"""evaluate_map: matching, scores and file formats on constructed maps."""
import json
import math
import subprocess

import pytest

from conftest import _node_executable

from yolo_store.cli.evaluate_map import run
from yolo_store.evaluation.map_quality import (EvaluationError, MapEntry, entries_from_documents, evaluate,
                                               load_entries, match, save_entries)


def E(label, x, y, z, **kw):
    return MapEntry(label, x, y, z, **kw)


TRUTH = [E('cup', 0, 0, 0), E('keyboard', 1, 0, 0), E('mouse', 1.3, 0, 0), E('tv', 2, 1, 0.5)]


def test_perfect_map_scores_one():
    objects = [E(t.label, t.x + 0.01, t.y, t.z) for t in TRUTH]
    s25, s50 = evaluate(objects, TRUTH)
    for s in (s25, s50):
        assert (s.matched, s.precision, s.recall, s.f1, s.duplicates) == (4, 1.0, 1.0, 1.0, 0)
        assert s.median_error == pytest.approx(0.01)
        assert s.max_error == pytest.approx(0.01)


def test_thresholds_and_errors_hand_computed():
    # cup 0.1 m off, keyboard 0.3 m off (only within 0.5), mouse 0.6 m off (never), tv missing.
    objects = [E('cup', 0.1, 0, 0), E('keyboard', 1, 0.3, 0), E('mouse', 1.3, 0, 0.6)]
    s25, s50 = evaluate(objects, TRUTH)
    assert s25.matched == 1 and s50.matched == 2
    assert s25.precision == pytest.approx(1 / 3) and s25.recall == pytest.approx(1 / 4)
    assert s25.f1 == pytest.approx(2 * (1 / 3) * (1 / 4) / (1 / 3 + 1 / 4))
    assert s50.precision == pytest.approx(2 / 3) and s50.recall == pytest.approx(2 / 4)
    assert s50.median_error == pytest.approx(0.2) and s50.max_error == pytest.approx(0.3)
    assert sorted(s50.missed) == [2, 3]
    assert s50.false_positives == [2]


def test_class_aware_never_matches_other_labels():
    objects = [E('bottle', 0, 0, 0)]   # right place, wrong class
    (s,) = evaluate(objects, TRUTH, thresholds=(0.5,))
    assert s.matched == 0 and s.precision == 0.0 and s.f1 == 0.0
    assert math.isnan(s.median_error)


def test_one_to_one_assignment_maximises_pairs():
    # Greedy nearest-first pairs object 0 with truth 1 (0.1 m) and then object 1 is 0.85 m from
    # truth 0: one pair. The optimum pairs both (0.3 m and 0.45 m).
    truth = [E('book', 0.0, 0, 0), E('book', 0.4, 0, 0)]
    objects = [E('book', 0.3, 0, 0), E('book', 0.85, 0, 0)]
    pairs = match(objects, truth, 0.5)
    assert [(i, j) for i, j, _ in pairs] == [(0, 0), (1, 1)]
    assert [d for _, _, d in pairs] == pytest.approx([0.3, 0.45])


def test_duplicates_are_same_label_extras_near_a_match():
    objects = [E('cup', 0, 0, 0), E('cup', 0.3, 0, 0), E('cup', 0, 0.9, 0), E('keyboard', 1.0, 0.1, 0),
               E('mouse', 1.0, 0.2, 0)]
    s25, s50 = evaluate(objects, TRUTH)
    # cup@0.3: within 0.5 of the matched cup -> duplicate; cup@0.9: too far -> extra;
    # mouse at 0.36 m from the true mouse matches within 0.5 m only.
    assert s25.duplicate_indices == [1] and s25.duplicates == 1
    assert sorted(s25.false_positives) == [1, 2, 4]
    assert s50.matched == 3 and s50.duplicates == 1


def test_csv_and_yaml_roundtrip(tmp_path):
    csv_path = tmp_path / 'truth.csv'
    csv_path.write_text('# desk objects\nlabel, x, y, z, lx, ly, lz\ncup,0.1,0.2,0.3,0.08,0.08,0.1\n'
                        'keyboard,1,2,3,,,\n')
    entries = load_entries(str(csv_path))
    assert [e.label for e in entries] == ['cup', 'keyboard']
    assert (entries[0].x, entries[0].lz) == (0.1, 0.1)
    assert math.isnan(entries[1].lx)
    yaml_path = tmp_path / 'truth.yaml'
    yaml_path.write_text('objects:\n  - {label: cup, x: 0.1, y: 0.2, z: 0.3}\n  - {label: tv, x: 1, y: 1, z: 1, lx: 0.5}\n')
    entries = load_entries(str(yaml_path))
    assert [(e.label, e.x, e.lx) for e in entries][1] == ('tv', 1.0, 0.5)
    out = tmp_path / 'map.csv'
    save_entries(str(out), [E('cup', 1, 2, 3, lx=0.1, ly=0.1, lz=0.2, extra={'shape': 'cylinder'})],
                 extra_columns=['shape'])
    back = load_entries(str(out))
    assert (back[0].label, back[0].z, back[0].lz, back[0].extra['shape']) == ('cup', 3.0, 0.2, 'cylinder')


@pytest.mark.parametrize('text, problem', [
    ('x,y,z\n1,2,3\n', 'header'),
    ('label,x,y,z\ncup,1,two,3\n', 'not a number'),
    ('label,x,y\ncup,1,2\n', 'no "z"'),
    ('label,x,y,z\ncup,1,nan,3\n', 'not finite'),
])
def test_bad_files_name_the_problem(tmp_path, text, problem):
    p = tmp_path / 'bad.csv'
    p.write_text(text)
    with pytest.raises(EvaluationError, match=problem):
        load_entries(str(p))


def test_object_documents_of_the_map_store():
    docs = [{'_id': 3, 'object_id': 3, 'kind': 'object', 'label': 'cup', 'shape': 'cylinder', 'weight': 4.0,
             'times_seen': 4, 'position': {'x': 1.0, 'y': 2.0, 'z': 0.5}, 'size': {'x': 0.1, 'y': 0.1, 'z': 0.12}}]
    (e,) = entries_from_documents(docs)
    assert (e.label, e.x, e.y, e.z, e.lz, e.extra['shape'], e.extra['times_seen']) == \
        ('cup', 1.0, 2.0, 0.5, 0.12, 'cylinder', 4)
    with pytest.raises(EvaluationError, match='position'):
        entries_from_documents([{'_id': 9, 'label': 'cup'}])
    # What the map does not show is not scored: unconfirmed and removed objects.
    hidden = [dict(docs[0], _id=4, object_id=4, confirmed=False), dict(docs[0], _id=5, object_id=5, removed=True),
              dict(docs[0], _id=6, object_id=6, kind='removed', removed=True)]
    assert [e.extra['id'] for e in entries_from_documents(docs + hidden)] == [3]
    assert [e.extra['id'] for e in entries_from_documents([dict(docs[0], confirmed=True)])] == [3]


def test_cli_on_files(tmp_path, capsys):
    truth = tmp_path / 'truth.yaml'
    truth.write_text('- {label: cup, x: 0, y: 0, z: 0}\n- {label: tv, x: 2, y: 0, z: 0}\n')
    mapf = tmp_path / 'map.csv'
    mapf.write_text('label,x,y,z\ncup,0.2,0,0\ntv,2,0.1,0\ntv,2.3,0.1,0\n')
    assert run([str(truth), '--map', str(mapf), '--json']) == 0
    scores = json.loads(capsys.readouterr().out)
    assert [s['matched'] for s in scores] == [2, 2]
    assert scores[0]['precision'] == pytest.approx(2 / 3) and scores[0]['duplicates'] == 1
    assert scores[1]['max_error'] == pytest.approx(0.2)
    assert run([str(truth), '--map', str(tmp_path / 'missing.csv')]) == 2
    assert 'does not exist' in capsys.readouterr().err


def test_cli_reads_the_objects_collection(mongo_server, tmp_path):
    import pymongo
    client = pymongo.MongoClient(mongo_server.uri)
    client.message_store.objects.insert_many([
        {'_id': 1, 'object_id': 1, 'kind': 'object', 'label': 'keyboard', 'shape': 'cube', 'weight': 9.0,
         'times_seen': 9, 'position': {'x': 1.05, 'y': 0, 'z': 0}, 'size': {'x': 0.4, 'y': 0.4, 'z': 0.05}},
        # neither shown nor scored: an unconfirmed and a removed mouse where the true mouse is
        {'_id': 2, 'object_id': 2, 'kind': 'object', 'confirmed': False, 'label': 'mouse', 'shape': 'cube',
         'weight': 1.0, 'times_seen': 1, 'position': {'x': 1.3, 'y': 0, 'z': 0}, 'size': {'x': 0.1, 'y': 0.06, 'z': 0.03}},
        {'_id': 3, 'object_id': 3, 'kind': 'removed', 'removed': True, 'label': 'mouse', 'shape': 'cube',
         'weight': 5.0, 'times_seen': 5, 'position': {'x': 1.3, 'y': 0, 'z': 0}, 'size': {'x': 0.1, 'y': 0.06, 'z': 0.03}},
        {'_id': 'map_state', 'kind': 'state', 'last_message_id': 12}])
    client.close()
    truth = tmp_path / 'truth.csv'
    truth.write_text('label,x,y,z\nkeyboard,1,0,0\nmouse,1.3,0,0\n')
    out = subprocess.run([_node_executable('evaluate_map'), str(truth), '--uri', mongo_server.uri],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    first = out.stdout.splitlines()[1].split()
    assert first[:6] == ['0.25', 'm', '1', '2', '1', '1.000']   # threshold, map, truth, matched, precision
    assert 'missed        mouse' in out.stdout
