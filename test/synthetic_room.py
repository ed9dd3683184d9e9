"""A rendered room holding the objects the map-quality rules are about, seen along a camera
path by a simulated detector (no rospy).

On a table: a mug, a bottle, a picture frame that the detector calls a ``laptop`` in 3 of
the frames that see it, and two monitors side by side; behind the table a chair with a
slatted backrest, 0.9 m in front of the wall.  The detector reports an object when at
least 30 % of its box's pixels show it, with a class-dependent rate, a box jittered by a
few pixels, and the camera pose it is lifted with is off by about a degree (as a 10 ms
clock offset at 1.7 rad/s).  ``room_map`` runs the real lifting, fusion and evidence
functions over it, as the nodes do.
"""
import math

import numpy as np

from rendered_scene import H, W, camera_pose, render
from yolo_store.mapping import lifting
from yolo_store.evaluation.map_quality import MapEntry
from yolo_store.mapping.fusion import Box, FusedMap
from yolo_store.mapping.existence import ExistenceTracker, evidence_step, prepare_frame

TABLE = ((0.8, 1.9), (-1.0, 1.0))
WALL_X = 3.55
TOP = 0.75


def _chair(x, y):
    w, seat_z, top = 0.44, 0.45, 0.95
    back_x = x + w / 2 - 0.02
    parts = [((x, y, seat_z - 0.015), (w, w, 0.03)), ((back_x, y, top - 0.02), (0.03, w, 0.04))]
    parts += [((x + sx * (w / 2 - 0.015), y + sy * (w / 2 - 0.015), (seat_z - 0.03) / 2), (0.03, 0.03, seat_z - 0.03))
              for sx in (-1, 1) for sy in (-1, 1)]
    parts += [((back_x, y + k * 0.075, (seat_z + top) / 2), (0.02, 0.025, top - seat_z))
              for k in (-2.5, -1.5, -0.5, 0.5, 1.5, 2.5)]
    return parts, (x, y, top / 2), (w, w, top)


# name -> (label, parts (boxes), cylinders, truth centre, truth size, detection rate)
def objects():
    chair_parts, chair_c, chair_s = _chair(2.2, -0.25)
    return {
        'mug': ('cup', [], [((1.25, 0.1, TOP + 0.05), 0.04, 0.10)], (1.25, 0.1, TOP + 0.05), (0.08, 0.08, 0.10), 0.5),
        'bottle': ('bottle', [], [((1.45, -0.35, TOP + 0.12), 0.035, 0.24)], (1.45, -0.35, TOP + 0.12),
                   (0.07, 0.07, 0.24), 0.5),
        'picture': ('laptop', [((1.15, -0.45, TOP + 0.1), (0.03, 0.25, 0.2))], [], None, None, 0.0),
        'monitor_l': ('tvmonitor', [((1.75, 0.32, TOP + 0.22), (0.06, 0.55, 0.34))], [], (1.75, 0.32, TOP + 0.22),
                      (0.06, 0.55, 0.34), 0.6),
        'monitor_r': ('tvmonitor', [((1.75, 0.9, TOP + 0.22), (0.06, 0.55, 0.34))], [], (1.75, 0.9, TOP + 0.22),
                      (0.06, 0.55, 0.34), 0.6),
        'chair': ('chair', chair_parts, [], chair_c, chair_s, 0.6),
    }


def truth():
    """The ground truth: the real objects (the picture frame is no COCO class)."""
    return [MapEntry(label, *c, *s) for label, _, _, c, s, _ in objects().values() if c is not None]


def camera_path(frames):
    """Poses on an arc in front of the table, 1.0-1.4 m high, looking at its middle."""
    out = []
    for k in range(frames):
        a = math.radians(-35 + 70 * k / max(frames - 1, 1))
        pos = np.array([1.35 - 1.3 * math.cos(a), 1.3 * math.sin(a), 1.2 + 0.2 * math.sin(3 * a)])
        look = np.array([1.5, 0.2, TOP + 0.1]) - pos
        yaw = math.degrees(math.atan2(look[1], look[0]))
        tilt = math.degrees(math.atan2(-look[2], math.hypot(look[0], look[1])))
        out.append(camera_pose(position=tuple(pos), tilt_deg=tilt, yaw_deg=yaw))
    return out


def observe(frames=120, seed=1, mislabels=3):
    """[(pose the cloud is lifted with, cloud, [(label, pixel box)])] along the path."""
    from scipy.spatial.transform import Rotation
    rng = np.random.default_rng(seed)
    objs = objects()
    allboxes, allcyl, owner = [], [], []
    for name, (_, parts, cyls, _, _, _) in objs.items():
        allboxes += parts
        owner += [name] * len(parts)
    for name, (_, _, cyls, _, _, _) in objs.items():
        allcyl += cyls
        owner += [name] * len(cyls)
    owner = np.array(owner + [''])          # hit index -1 (background) -> ''
    seen_picture, out = [], []
    for k, pose in enumerate(camera_path(frames)):
        xyz, hit = render(pose, allboxes, table=TABLE, wall_x=WALL_X, cylinders=allcyl, noise=rng, hits=True)
        seen = owner[hit] if len(owner) > 1 else np.full(hit.shape, '')
        dets = []
        for name, (label, _, _, _, _, rate) in objs.items():
            mine = (seen == name) & np.isfinite(xyz[..., 2])
            if mine.sum() < 30:
                continue
            vv, uu = np.nonzero(mine)
            box = (int(uu.min()), int(vv.min()), int(uu.max()) + 1, int(vv.max()) + 1)
            if name != 'chair' and mine.sum() < 0.3 * (box[2] - box[0]) * (box[3] - box[1]):
                continue                    # mostly hidden (a chair's slats fill little of their box)
            if name == 'picture':
                seen_picture.append((k, box))
                continue
            if rng.random() < rate:
                w, h = box[2] - box[0], box[3] - box[1]
                j = rng.uniform(-0.08, 0.08, 4) * np.array([w, h, w, h])
                box = tuple(int(np.clip(round(b + d), 0, lim)) for b, d, lim in zip(box, j, (W, H, W, H)))
                dets.append((label, box))
        out.append([pose, xyz, dets])
    for i in rng.choice(len(seen_picture), size=min(mislabels, len(seen_picture)), replace=False):
        k, box = seen_picture[i]
        out[k][2].append(('laptop', box))
    for entry in out:
        err = np.eye(4)
        err[:3, :3] = Rotation.from_rotvec(np.radians(1.0) / math.sqrt(3) * rng.normal(size=3)).as_matrix()
        entry[0] = entry[0] @ err
    return out


def room_map(observations, config, lift_params=lifting.LiftParams(), evidence=True):
    """The FusedMap of the observations, lifted, fused and (with ``evidence``) checked
    against each cloud as the object_mapping and object_map nodes do."""
    fused, tracker = FusedMap(config), ExistenceTracker()
    for k, (pose, xyz, dets) in enumerate(observations):
        stamp_ns = (k + 1) * 33000000
        lifted = lifting.lift_boxes(xyz, [b for _, b in dets], pose, params=lift_params,
                                    labels=[label for label, _ in dets])
        result = fused.update_boxes(k + 1, [Box(tuple(r.centre), tuple(r.size), label, 0.8, stamp_ns, r.cut)
                                            for (label, _), r in zip(dets, lifted) if r.ok])
        if evidence:
            tracker.forget(result.removed)
            _, _, gone = evidence_step(fused, tracker, prepare_frame(stamp_ns, xyz, pose, downsample=2),
                                       result.changed)
            for object_id in gone:
                fused.remove(object_id)
                tracker.forget([object_id])
    return fused


def entries(fused):
    return [MapEntry(o.label, *o.position, *o.size) for o in fused.confirmed_objects()]
