"""How far two detectors agree on the same images (no rospy): the share of one's boxes
that the other found too (same class, IoU at least ``min_iou``)."""
import numpy as np


def _corners(detections):
    return np.array([(d.xmin, d.ymin, d.xmax, d.ymax) for d in detections], np.float64).reshape(-1, 4)


def iou_matrix(a, b):
    """IoU of every box of a (N x 4 corners) with every box of b (M x 4)."""
    iw = np.clip(np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    ih = np.clip(np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    inter = iw * ih
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1), 0.0)


def box_agreement(reference, other, min_iou=0.5):
    """(matched, total): of the ``reference`` boxes (a list per image of Detection-like
    objects with class_id and corners), how many have a box of the same class in
    ``other``'s list of that image overlapping by at least ``min_iou``."""
    if len(reference) != len(other):
        raise ValueError('%d images of reference detections but %d of the other' % (len(reference), len(other)))
    matched = total = 0
    for ref, oth in zip(reference, other):
        total += len(ref)
        if not ref or not oth:
            continue
        same = np.array([r.class_id for r in ref])[:, None] == np.array([o.class_id for o in oth])[None, :]
        hit = same & (iou_matrix(_corners(ref), _corners(oth)) >= min_iou)
        matched += int(hit.any(axis=1).sum())
    return matched, total
