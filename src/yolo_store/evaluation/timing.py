"""Per-stage timing of a run (no rospy): median and p95 per node and stage, text and PNG.

Input: the ``yolo_store/StageTiming`` messages of ``timing``, as a
CSV recorded by ``timing_report --record`` or the demo (columns ``stamp, node,
message_id, stage, ms``, one row per stage of one input), or straight from a
rosbag that recorded the topic.

The stages follow the pipeline: ``parse`` (cloud to arrays), ``detect`` (YOLO
service call), ``lift`` (2D boxes to 3D map boxes), ``store`` (database
acknowledgement), ``fusion`` (map node update), ``total``; any other stage a
node reports is listed after them. ``skipped`` marks inputs a node did not
process and is counted, not timed.
"""
import csv
import os
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

CSV_COLUMNS = ('stamp', 'node', 'message_id', 'stage', 'ms')
STAGE_ORDER = ('parse', 'detect', 'transform', 'lift', 'store', 'fusion', 'total')
STAGE_TITLES = {'parse': 'cloud parse', 'detect': 'detector', 'transform': 'tf lookup', 'lift': '2D->3D', 'store': 'store',
                'fusion': 'fusion', 'total': 'total'}
SKIPPED = 'skipped'


class TimingError(ValueError):
    """A timing file that cannot be used; the text says what is wrong."""


@dataclass
class TimingRow:
    stamp: float
    node: str
    message_id: int
    stage: str
    ms: float


def rows_of_message(msg):
    """TimingRows of one StageTiming message (stages and ms of equal length)."""
    stamp = msg.header.stamp.to_sec() if hasattr(msg.header.stamp, 'to_sec') else float(msg.header.stamp)
    node = msg.node.strip('/')
    n = min(len(msg.stages), len(msg.ms))
    return [TimingRow(stamp, node, int(msg.message_id), str(msg.stages[i]), float(msg.ms[i])) for i in range(n)]


class CsvWriter:
    """Appends timing rows to a CSV file, flushed per message (a killed run keeps its rows)."""

    def __init__(self, path):
        self._file = open(path, 'w', newline='')
        self._csv = csv.writer(self._file)
        self._csv.writerow(CSV_COLUMNS)
        self._file.flush()

    def write(self, rows):
        for r in rows:
            self._csv.writerow(['%.6f' % r.stamp, r.node, r.message_id, r.stage, '%.4f' % r.ms])
        self._file.flush()

    def close(self):
        self._file.close()


def load_csv(path):
    if not os.path.exists(path):
        raise TimingError('%s does not exist' % path)
    rows = []
    with open(path, newline='') as f:
        reader = csv.DictReader(f)
        missing = [c for c in CSV_COLUMNS if c not in (reader.fieldnames or [])]
        if missing:
            raise TimingError('%s: missing column(s) %s (expected header %s)' % (path, ', '.join(missing),
                                                                                ','.join(CSV_COLUMNS)))
        for i, r in enumerate(reader):
            try:
                rows.append(TimingRow(float(r['stamp']), r['node'], int(r['message_id']), r['stage'], float(r['ms'])))
            except (TypeError, ValueError) as e:
                raise TimingError('%s line %d: %s' % (path, i + 2, e))
    return rows


def load_bag(path, topic='timing'):
    """The rows of ``topic`` in the bag; a relative name is taken from the root namespace
    (``timing`` is ``/timing``, a pipeline in ``robot1`` records ``/robot1/timing``)."""
    import rosbag
    rows = []
    topic = topic if topic.startswith('/') else '/' + topic
    with rosbag.Bag(path) as bag:
        for _, msg, _ in bag.read_messages(topics=[topic]):
            rows.extend(rows_of_message(msg))
    return rows


def load(path, topic='timing'):
    return load_bag(path, topic) if path.endswith('.bag') else load_csv(path)


def _stage_key(stage):
    return (STAGE_ORDER.index(stage) if stage in STAGE_ORDER else len(STAGE_ORDER), stage)


@dataclass
class StageStats:
    node: str
    stage: str
    n: int
    median: float
    p95: float
    mean: float
    max: float


def summarize(rows):
    """(list of StageStats ordered by node then pipeline stage, {node: skipped count})."""
    groups = OrderedDict()
    skipped = {}
    for r in rows:
        if r.stage == SKIPPED:
            skipped[r.node] = skipped.get(r.node, 0) + 1
            continue
        groups.setdefault((r.node, r.stage), []).append(r.ms)
    stats = []
    for (node, stage) in sorted(groups, key=lambda k: (k[0], _stage_key(k[1]))):
        v = np.asarray(groups[(node, stage)], float)
        stats.append(StageStats(node, stage, len(v), float(np.median(v)), float(np.percentile(v, 95)),
                                float(v.mean()), float(v.max())))
    return stats, skipped


def format_summary(stats, skipped=None):
    lines = ['%-16s %-12s %6s %10s %10s %10s %10s' % ('node', 'stage', 'n', 'median ms', 'p95 ms', 'mean ms', 'max ms')]
    for s in stats:
        lines.append('%-16s %-12s %6d %10.2f %10.2f %10.2f %10.2f' % (
            s.node, STAGE_TITLES.get(s.stage, s.stage), s.n, s.median, s.p95, s.mean, s.max))
    for node, n in sorted((skipped or {}).items()):
        lines.append('%-16s %-12s %6d' % (node, SKIPPED, n))
    return '\n'.join(lines)


def per_frame(rows):
    """{(node, stage): (stamps sorted, ms)} for the per-frame plots."""
    out = {}
    for r in rows:
        if r.stage != SKIPPED:
            out.setdefault((r.node, r.stage), []).append((r.stamp, r.ms))
    return {k: tuple(np.array(c) for c in zip(*sorted(v))) for k, v in out.items()}


def plot(rows, path, title='yolo_store timing per input'):
    """PNG like the thesis's Figures 6.6-6.8: per node, each stage's duration per input
    (over the input's time in the run) and each stage's histogram."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    series = per_frame(rows)
    if not series:
        raise TimingError('no timing rows to plot')
    nodes = sorted({k[0] for k in series})
    stages = sorted({k[1] for k in series}, key=_stage_key)
    ncols = max(len(stages), 2)
    fig = plt.figure(figsize=(3.2 * ncols, 3.0 * (len(nodes) + 1)))
    grid = fig.add_gridspec(len(nodes) + 1, ncols)
    t0 = min(s[0][0] for s in series.values())
    colors = {st: plt.cm.tab10(i % 10) for i, st in enumerate(stages)}
    for row, node in enumerate(nodes):
        ax = fig.add_subplot(grid[row, :])
        for st in stages:
            if (node, st) in series:
                t, ms = series[(node, st)]
                ax.plot(t - t0, ms, '-', lw=0.8, color=colors[st],
                        label='%s (median %.1f ms)' % (STAGE_TITLES.get(st, st), np.median(ms)))
        ax.set_title('%s: duration per input' % node)
        ax.set_xlabel('time in the sequence [s]')
        ax.set_ylabel('ms')
        ax.grid(alpha=0.3)
        ax.legend(loc='upper right', fontsize=8)
    hist_row = len(nodes)
    for col, st in enumerate(stages):
        ax = fig.add_subplot(grid[hist_row, col])
        for node in nodes:
            if (node, st) in series:
                ms = series[(node, st)][1]
                ax.hist(ms, bins=40, color=colors[st], alpha=0.8 if len(nodes) == 1 else 0.5, label=node)
                ax.axvline(np.median(ms), color='k', lw=0.8, ls='--')
        ax.set_title('%s histogram' % STAGE_TITLES.get(st, st), fontsize=9)
        ax.set_xlabel('ms')
        ax.set_ylabel('inputs')
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
