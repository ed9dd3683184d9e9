"""timing_report: statistics per stage, CSV/bag input, PNG, the recorder over a real master."""
import subprocess

import numpy as np
import pytest

from conftest import _node_executable

from helpers import wait_for
from yolo_store.cli.timing_report import run
from yolo_store.evaluation.timing import (CsvWriter, TimingError, TimingRow, format_summary, load_bag, load_csv,
                                          plot, rows_of_message, summarize)


def timing_msg(stamp, stages, ms, node='/object_mapping', message_id=1):
    import rospy
    from yolo_store.msg import StageTiming
    m = StageTiming(node=node, message_id=message_id, stages=list(stages), ms=list(ms))
    m.header.stamp = rospy.Time.from_sec(stamp)
    return m


def constructed_rows():
    rows = []
    for i in range(20):   # detect 1..20 ms, parse constant 0.5, lift 2*i; two skipped inputs
        t = 100.0 + i / 30
        rows += [TimingRow(t, 'object_mapping', i + 1, 'parse', 0.5),
                 TimingRow(t, 'object_mapping', i + 1, 'detect', float(i + 1)),
                 TimingRow(t, 'object_mapping', i + 1, 'lift', 2.0 * i)]
        rows.append(TimingRow(t, 'object_map', i + 1, 'fusion', 0.25))
    rows += [TimingRow(101.0, 'object_mapping', 0, 'skipped', 0.0)] * 2
    return rows


def test_median_and_p95_per_stage_hand_computed():
    stats, skipped = summarize(constructed_rows())
    by = {(s.node, s.stage): s for s in stats}
    assert [(s.node, s.stage) for s in stats] == [('object_map', 'fusion'), ('object_mapping', 'parse'),
                                                  ('object_mapping', 'detect'), ('object_mapping', 'lift')]
    d = by[('object_mapping', 'detect')]
    assert (d.n, d.median, d.max) == (20, 10.5, 20.0)
    assert d.p95 == pytest.approx(19.05)      # numpy linear interpolation: 1 + 0.95 * 19
    assert by[('object_mapping', 'lift')].median == pytest.approx(19.0)
    assert by[('object_map', 'fusion')].p95 == pytest.approx(0.25)
    assert skipped == {'object_mapping': 2}
    text = format_summary(stats, skipped)
    assert 'detector' in text and '2D->3D' in text and 'cloud parse' in text
    assert text.splitlines()[-1].split() == ['object_mapping', 'skipped', '2']


def test_csv_roundtrip_and_bad_csv(tmp_path):
    path = str(tmp_path / 't.csv')
    w = CsvWriter(path)
    w.write(rows_of_message(timing_msg(1305031453.359684, ['parse', 'detect', 'total'], [0.3, 41.5, 45.25])))
    w.close()
    rows = load_csv(path)
    assert [(r.node, r.stage, r.ms) for r in rows] == [('object_mapping', 'parse', 0.3),
                                                       ('object_mapping', 'detect', 41.5),
                                                       ('object_mapping', 'total', 45.25)]
    assert rows[0].stamp == pytest.approx(1305031453.359684, abs=1e-6)
    bad = tmp_path / 'bad.csv'
    bad.write_text('stamp,node,ms\n1,a,2\n')
    with pytest.raises(TimingError, match='message_id, stage'):
        load_csv(str(bad))
    assert run([str(tmp_path / 'none.csv')]) == 2


def test_png_shows_every_stage(tmp_path):
    import matplotlib.image
    path = plot(constructed_rows(), str(tmp_path / 'timing.png'))
    img = matplotlib.image.imread(path)
    assert img.shape[0] > 500 and img.shape[1] > 900
    # Not a blank canvas: plotted lines and bars make many distinct colours.
    assert len(np.unique((img[:, :, :3] * 255).astype(int).reshape(-1, 3), axis=0)) > 50


def test_bag_input(tmp_path):
    import rosbag
    path = str(tmp_path / 'timing.bag')
    with rosbag.Bag(path, 'w') as bag:
        for i in range(5):
            m = timing_msg(10.0 + i, ['parse', 'detect'], [1.0, 10.0 * (i + 1)], message_id=i + 1)
            bag.write('/timing', m, m.header.stamp)
    rows = load_bag(path)
    stats, _ = summarize(rows)
    assert {(s.stage, s.median) for s in stats} == {('parse', 1.0), ('detect', 30.0)}


def test_recorder_over_a_real_master(rospy_node, tmp_path):
    import rospy
    from yolo_store.msg import StageTiming
    csv_path = tmp_path / 'rec.csv'
    topic = '/test_timing_report/timing'
    proc = subprocess.Popen([_node_executable('timing_report'), '--record', str(csv_path),
                             '--topic', topic], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        pub = rospy.Publisher(topic, StageTiming, queue_size=100)
        wait_for(lambda: pub.get_num_connections() > 0, 30, what='the recorder to subscribe')
        for i in range(30):
            pub.publish(timing_msg(50.0 + i / 30, ['parse', 'detect', 'store'], [0.4, 20.0 + i, 3.0], message_id=i + 1))
        wait_for(lambda: csv_path.exists() and len(csv_path.read_text().splitlines()) == 1 + 90, 20,
                 what='90 rows in the CSV')
    finally:
        proc.send_signal(2)
        out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0, out
    assert 'detector' in out and 'store' in out
    stats, _ = summarize(load_csv(str(csv_path)))
    assert {s.stage: s.median for s in stats} == {'parse': 0.4, 'detect': 34.5, 'store': 3.0}
