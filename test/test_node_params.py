"""Every node reads its ``~`` parameters through one loader: an unknown key, a renamed
one or a bad value is one fatal log line naming node, key and problem, and exit 2."""
import pytest


def exits(node, timeout=40):
    try:
        return node.proc.wait(timeout=timeout)
    except Exception:
        return None


@pytest.mark.parametrize('script, name, params, text', [
    ('object_map_node', 't_par_map', {'evidence_enabld': True},
     'object_map: parameter evidence_enabld: unknown parameter (did you mean evidence_enabled?)'),
    ('object_mapping_node', 't_par_mapping', {'ignore_labels': '[person]'},
     'object_mapping: parameter ignore_labels: was renamed: use exclude_classes'),
    ('yolo_node', 't_par_yolo', {'confidence_treshold': 0.3},
     'yolo: parameter confidence_treshold: unknown parameter (did you mean confidence_threshold?)'),
    ('database_node', 't_par_db', {'server_timeout': 2.0},
     'database: parameter server_timeout: unknown parameter (did you mean server_timeout_s?)'),
])
def test_an_unknown_key_makes_the_node_exit_2(start_node, script, name, params, text):
    node = start_node(script, name=name, params=params)
    assert exits(node) == 2, node.log()[-3000:]
    log = node.log()
    assert text in log, log[-3000:]


def test_a_bad_value_in_a_group_makes_object_map_exit_2(start_node):
    node = start_node('object_map_node', name='t_par_map2', params={'min_overlap': 2.0})
    assert exits(node) == 2, node.log()[-3000:]
    assert 'object_map: parameter min_overlap: min_overlap must be in (0, 1]' in node.log()


def test_mongo_server_logs_an_unknown_key_and_stays_up_serving_nothing(start_node):
    # respawn="true": exiting would only repeat the error, so it stays up (doc/database.md)
    from helpers import wait_for
    node = start_node('mongo_server', name='t_par_mongo', params={'check_period': 0.5})
    wait_for(lambda: 'not serving' in node.log(), 30, what='mongo_server refusing its parameters')
    assert ('mongo_server: parameter check_period: unknown parameter (did you mean check_period_s?); '
            'not serving') in node.log()
    assert node.running()


def test_an_unknown_key_makes_play_tum_exit_2(start_node):
    node = start_node('play_tum', name='t_par_player', params={'data': '/nonexistent', 'max_frame': 3})
    assert exits(node) == 2, node.log()[-3000:]
    assert 'play_tum: parameter max_frame: unknown parameter (did you mean max_frames?)' in node.log()
