#!/usr/bin/env python3
"""Draw ground-truth (or map) boxes into frames of a TUM RGB-D sequence, to check them by eye.

Each row of the CSV (``label,x,y,z,lx,ly,lz`` in the world/map frame, as
``yolo_store.evaluation.map_quality.load_entries`` reads it) is an axis-aligned box; its 12
edges are projected through the frame's ground-truth pose with the fr1 default
intrinsics and drawn with the label, one PNG per frame (index into the
sequence's associated frames, as ``yolo_store.conversions.tum.read_frames`` orders them).
There is no occlusion test: a box hidden behind something else is drawn too.

    source .build/setup.bash
    python3 tools/groundtruth_views.py test/data/tum_fr1_desk_groundtruth.csv \\
        ../shared/data/tum_fr1_desk --frames 40 200 400 --out /tmp/gtviews
"""
import argparse
import os
import sys

import cv2
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), 'src'))
from yolo_store.conversions import tum  # noqa: E402
from yolo_store.evaluation.map_quality import load_entries  # noqa: E402
from yolo_store.conversions.transforms import pose_to_matrix  # noqa: E402

# Corner i has bit 0/1/2 set for +x/+y/+z; an edge joins corners differing in one bit.
_SIGNS = np.array([[(i >> k) & 1 for k in range(3)] for i in range(8)], float) - 0.5
_EDGES = np.array([(i, i | 1 << k) for i in range(8) for k in range(3) if not i & 1 << k])
_NEAR = 0.05   # [m] edges are clipped to points at least this far in front of the camera


def box_edges(entries):
    """(N, 12, 2, 3) world end points of the edges of each entry's box (NaN extents: 0)."""
    centre = np.array([[e.x, e.y, e.z] for e in entries], float)
    size = np.nan_to_num(np.array([[e.lx, e.ly, e.lz] for e in entries], float))
    corners = centre[:, None, :] + _SIGNS[None] * size[:, None, :]
    return corners[:, _EDGES]


def project_edges(edges, world_to_camera, fx, fy, cx, cy):
    """Pixel end points (..., 2, 2) of world edges (..., 2, 3), clipped to z >= _NEAR,
    and a mask of the edges with anything in front of the camera."""
    c = edges @ world_to_camera[:3, :3].T + world_to_camera[:3, 3]
    a, b = c[..., 0, :], c[..., 1, :]
    visible = (a[..., 2] >= _NEAR) | (b[..., 2] >= _NEAR)
    dz = b[..., 2] - a[..., 2]
    with np.errstate(divide='ignore', invalid='ignore'):
        t = np.where(np.abs(dz) > 1e-12, (_NEAR - a[..., 2]) / dz, 0.0)
    cut = a + t[..., None] * (b - a)
    a = np.where((a[..., 2] < _NEAR)[..., None], cut, a)
    b = np.where((b[..., 2] < _NEAR)[..., None], cut, b)
    ends = np.stack([a, b], axis=-2)
    with np.errstate(divide='ignore', invalid='ignore'):
        uv = np.stack([fx * ends[..., 0] / ends[..., 2] + cx, fy * ends[..., 1] / ends[..., 2] + cy], axis=-1)
    return uv, visible


def draw(rgb, entries, world_to_camera, intrinsics):
    """BGR image with the boxes of ``entries`` drawn into ``rgb``."""
    img = np.ascontiguousarray(rgb[:, :, ::-1])
    if not entries:
        return img
    uv, visible = project_edges(box_edges(entries), world_to_camera, **intrinsics)
    h, w = img.shape[:2]
    centres = np.array([[e.x, e.y, e.z] for e in entries]) @ world_to_camera[:3, :3].T + world_to_camera[:3, 3]
    with np.errstate(divide='ignore', invalid='ignore'):
        cuv = np.stack([intrinsics['fx'] * centres[:, 0] / centres[:, 2] + intrinsics['cx'],
                        intrinsics['fy'] * centres[:, 1] / centres[:, 2] + intrinsics['cy']], axis=1)
    for n, e in enumerate(entries):
        ends = uv[n][visible[n]].reshape(-1, 2)
        inside = ends[(ends[:, 0] >= 0) & (ends[:, 0] < w) & (ends[:, 1] >= 0) & (ends[:, 1] < h)]
        if not len(inside):
            continue   # no corner or clipped end point in the image: skipped
        colour = tuple(int(v) for v in cv2.cvtColor(np.uint8([[[(n * 37) % 180, 255, 255]]]), cv2.COLOR_HSV2BGR)[0, 0])
        pts = np.clip(uv[n][visible[n]], -1e4, 1e4).round().astype(np.int32)
        cv2.polylines(img, list(pts), False, colour, 2, cv2.LINE_AA)
        # label at the projected centre, or at the visible corners' mean when the centre is off the image
        u, v = cuv[n] if centres[n, 2] > _NEAR and 0 <= cuv[n, 0] < w and 0 <= cuv[n, 1] < h else inside.mean(0)
        text = '%d %s' % (n, e.label)
        org = (int(np.clip(u, 0, w - 60)), int(np.clip(v, 12, h - 4)))
        cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1, cv2.LINE_AA)
    return img


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('csv', help='label,x,y,z,lx,ly,lz file (ground truth or an exported map)')
    ap.add_argument('sequence', help='TUM RGB-D folder (rgb/, depth/, associations.txt, groundtruth.txt)')
    ap.add_argument('--frames', type=int, nargs='+', default=[40, 200, 400], help='frame indices')
    ap.add_argument('--out', default='gtviews', help='folder for frame_NNNN.png')
    args = ap.parse_args(argv)

    entries = load_entries(args.csv)
    frames = tum.read_frames(args.sequence)
    trajectory = tum.Trajectory.load(os.path.join(args.sequence, 'groundtruth.txt'))
    os.makedirs(args.out, exist_ok=True)
    for i in args.frames:
        frame = frames[i]
        pose = trajectory.pose_at(frame.stamp)
        if pose is None:
            print('frame %d: no ground-truth pose, skipped' % i)
            continue
        img = draw(tum.load_rgb(frame.rgb_path), entries, np.linalg.inv(pose_to_matrix(*pose)),
                   tum.TUM_FR1_INTRINSICS)
        cv2.putText(img, 'frame %d' % i, (5, 470), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 255), 2)
        path = os.path.join(args.out, 'frame_%04d.png' % i)
        cv2.imwrite(path, img)
        print(path)


if __name__ == '__main__':
    main()
