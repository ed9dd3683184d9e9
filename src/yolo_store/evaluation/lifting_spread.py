"""Consistency of the lifting estimators on a recorded TUM RGB-D sequence (no rospy).

Every ``step``-th frame: the real detector on the RGB image, the organized cloud
from the registered depth (``cloud.depth_to_xyz``), the ground-truth pose as
map <- camera, and each estimator on the same boxes.  Boxes of one static
object seen in different frames should give the same centre; the spread of
those centres measures an estimator.
"""
from dataclasses import dataclass

import numpy as np

from yolo_store.mapping import lifting

from yolo_store.conversions import tum
from yolo_store.conversions.cloud import depth_to_xyz
from yolo_store.conversions.transforms import pose_to_matrix


@dataclass
class Observation:
    frame: int
    label: str
    score: float
    box: tuple
    centres: dict        # estimator -> (3,) centre, or None when that estimator dropped the box


def observe_sequence(folder, detector, step=1, estimators=lifting.ESTIMATORS, labels=None,
                     params=lifting.LiftParams()):
    """Observations of every detection in every ``step``-th frame with a ground-truth pose."""
    frames = tum.read_frames(folder)
    trajectory = tum.Trajectory.load('%s/groundtruth.txt' % folder)
    out = []
    for i, frame in enumerate(frames[::step]):
        pose = trajectory.pose_at(frame.stamp)
        if pose is None:
            continue
        dets = [d for d in detector.detect(tum.load_rgb(frame.rgb_path)) if labels is None or d.label in labels]
        if not dets:
            continue
        xyz = depth_to_xyz(tum.load_depth(frame.depth_path), **tum.TUM_FR1_INTRINSICS)
        m = pose_to_matrix(*pose)
        boxes = [(int(d.xmin), int(d.ymin), int(d.xmax), int(d.ymax)) for d in dets]
        per_est = {e: lifting.lift_boxes(xyz, boxes, m, e, params) for e in estimators}
        for j, d in enumerate(dets):
            out.append(Observation(i * step, d.label, d.score, boxes[j],
                                   {e: (per_est[e][j].centre if per_est[e][j].ok else None) for e in estimators}))
    return out


def group_objects(observations, radius=0.25, min_count=10):
    """Groups of observations of one object: same label, single-linkage within
    ``radius`` on the mean of the estimators' centres (neutral between them).
    Returns [(label, [Observation])], largest first; groups under ``min_count`` dropped."""
    groups = []
    for label in sorted({o.label for o in observations}):
        obs = [o for o in observations if o.label == label and all(c is not None for c in o.centres.values())]
        if not obs:
            continue
        pts = np.array([np.mean(list(o.centres.values()), axis=0) for o in obs])
        comp = np.arange(len(pts))
        d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) < radius
        changed = True
        while changed:                      # connected components by label propagation
            new = np.array([comp[d[i]].min() for i in range(len(pts))])
            changed = (new != comp).any()
            comp = new
        for c in np.unique(comp):
            members = [obs[i] for i in np.nonzero(comp == c)[0]]
            if len(members) >= min_count:
                groups.append((label, members))
    groups.sort(key=lambda g: -len(g[1]))
    return groups


def spread(centres):
    """Median distance [m] of centres (N, 3) from their median."""
    c = np.asarray(centres, float)
    return float(np.median(np.linalg.norm(c - np.median(c, axis=0), axis=1)))


def spread_table(observations, groups, estimators=lifting.ESTIMATORS, radius=0.4):
    """Per object group: (label, n_common, {estimator: (spread on the detections all
    estimators lifted [m], spread on all detections this estimator lifted [m], count)}).

    A detection counts for a group when its centre (by that estimator) is within
    ``radius`` of the group's reference (median of the common centres) and nearer
    to it than to any other group of the same label.
    """
    refs = [(label, np.median([np.mean(list(o.centres.values()), axis=0) for o in members], axis=0))
            for label, members in groups]
    rows = []
    for gi, (label, members) in enumerate(groups):
        row = {}
        for e in estimators:
            common = spread([o.centres[e] for o in members])
            own = []
            for o in observations:
                c = o.centres.get(e)
                if o.label != label or c is None:
                    continue
                d = [(np.linalg.norm(c - r), k) for k, (lab, r) in enumerate(refs) if lab == label]
                best = min(d)
                if best[1] == gi and best[0] < radius:
                    own.append(c)
            row[e] = (common, spread(own) if own else float('nan'), len(own))
        rows.append((label, len(members), row))
    return rows


def lifted_fraction(observations, estimators=lifting.ESTIMATORS):
    """{label: {estimator: fraction of that label's detections the estimator lifted}}."""
    out = {}
    for label in sorted({o.label for o in observations}):
        obs = [o for o in observations if o.label == label]
        out[label] = {e: sum(o.centres[e] is not None for o in obs) / len(obs) for e in estimators}
    return out
