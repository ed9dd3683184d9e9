"""Sequences in the TUM RGB-D benchmark layout (no rospy).

A folder with ``rgb.txt`` + ``depth.txt`` (or ``associations.txt``), ``rgb/``,
``depth/`` (16-bit PNG, metres = value / depth_scale) and optionally
``groundtruth.txt`` (``timestamp tx ty tz qx qy qz qw``: pose of the camera's
optical frame in the world frame).  Sturm et al., IROS 2012.

A folder may also hold ``camera.yaml`` with its own ``depth_scale``, ``fx``, ``fy``,
``cx``, ``cy`` (``read_camera``), e.g. for depth stored in millimetres.
"""
import math
import numbers
import os
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from yolo_store.conversions.transforms import slerp

# The benchmark's depth images are registered to the colour image with these default
# intrinsics, which it recommends for back-projecting its depth (not the per-camera
# calibration), and store depth x 5000.
TUM_FR1_INTRINSICS = dict(fx=525.0, fy=525.0, cx=319.5, cy=239.5)
TUM_DEPTH_SCALE = 5000.0
# The player's camera when neither its parameters nor a camera.yaml say otherwise.
TUM_CAMERA = dict(depth_scale=TUM_DEPTH_SCALE, **TUM_FR1_INTRINSICS)
CAMERA_KEYS = ('depth_scale', 'fx', 'fy', 'cx', 'cy')
CAMERA_FILE = 'camera.yaml'


class CameraConfigError(ValueError):
    """A camera setting (depth scale or intrinsics) that cannot be used."""


def check_camera(values, where):
    """``values`` (a mapping of some of ``CAMERA_KEYS``) as floats; a ``CameraConfigError``
    naming ``where`` and the key for an unknown key, a value that is not a number, or one
    that is not finite and positive."""
    if not isinstance(values, Mapping):
        raise CameraConfigError('%s: expected a mapping of %s, got %r' % (where, ', '.join(CAMERA_KEYS), values))
    out = {}
    for key, value in values.items():
        if key not in CAMERA_KEYS:
            raise CameraConfigError('%s: unknown key %r (known: %s)' % (where, key, ', '.join(CAMERA_KEYS)))
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise CameraConfigError('%s: %s must be a number, got %r' % (where, key, value))
        value = float(value)
        if not (math.isfinite(value) and value > 0):
            raise CameraConfigError('%s: %s must be a positive number, got %r' % (where, key, value))
        out[key] = value
    return out


def read_camera(folder, defaults=None, overrides=None, defaults_from='camera defaults',
                overrides_from='camera overrides'):
    """Depth scale and intrinsics of the sequence in ``folder``: a dict of the five
    ``CAMERA_KEYS`` (floats).

    Each value comes from ``overrides`` if given there, else from ``folder/camera.yaml`` when
    the file exists and has the key, else from ``defaults`` (``TUM_CAMERA`` when None).
    ``defaults`` must have all five keys; ``camera.yaml`` and ``overrides`` may have some.
    Anything wrong (unreadable YAML, unknown key, a value that is not a positive number)
    raises ``CameraConfigError`` naming the file (or ``defaults_from`` / ``overrides_from``)
    and the key."""
    camera = check_camera(TUM_CAMERA if defaults is None else defaults, defaults_from)
    missing = [k for k in CAMERA_KEYS if k not in camera]
    if missing:
        raise CameraConfigError('%s: %s missing' % (defaults_from, ', '.join(missing)))
    path = os.path.join(folder, CAMERA_FILE)
    if os.path.exists(path):
        import yaml
        try:
            with open(path) as f:
                values = yaml.safe_load(f)
        except (OSError, yaml.YAMLError) as e:
            raise CameraConfigError('%s: cannot read it: %s' % (path, e))
        if values is None:
            raise CameraConfigError('%s is empty: give some of %s, or remove it' % (path, ', '.join(CAMERA_KEYS)))
        camera.update(check_camera(values, path))
    camera.update(check_camera(overrides or {}, overrides_from))
    return camera


@dataclass
class Frame:
    rgb_stamp: float      # colour image stamp [s]
    rgb_path: str
    depth_stamp: float    # depth image stamp [s]
    depth_path: str

    @property
    def stamp(self):
        """The frame's stamp: when its depth, the cloud's points, was measured.

        The Kinect takes colour and depth up to 20 ms apart; with the camera turning
        at 1 rad/s the pose at the colour stamp puts the points a few pixels off
        (enough for the table behind a book to look like the book had gone)."""
        return self.depth_stamp


def _read_list(path):
    rows = []
    with open(path) as f:
        for line in f:
            line = line.strip()
            if not line or line.startswith('#'):
                continue
            rows.append(line.split())
    return rows


def associate(rgb_rows, depth_rows, max_difference=0.02):
    """Greedy one-to-one matching of stamps, as the benchmark's associate.py."""
    rgb = [(float(r[0]), r[1]) for r in rgb_rows]
    depth = [(float(d[0]), d[1]) for d in depth_rows]
    d_stamps = np.array([d[0] for d in depth])
    candidates = []
    for i, (t, _) in enumerate(rgb):
        diff = np.abs(d_stamps - t)
        for j in np.nonzero(diff < max_difference)[0]:
            candidates.append((diff[j], i, j))
    candidates.sort()
    used_r, used_d, pairs = set(), set(), []
    for _, i, j in candidates:
        if i in used_r or j in used_d:
            continue
        used_r.add(i)
        used_d.add(j)
        pairs.append((i, j))
    pairs.sort()
    return [(rgb[i][0], rgb[i][1], depth[j][0], depth[j][1]) for i, j in pairs]


def read_frames(folder):
    """Frames of a sequence in time order (associations.txt, else rgb.txt + depth.txt)."""
    assoc = os.path.join(folder, 'associations.txt')
    if os.path.exists(assoc):
        rows = [(float(r[0]), r[1], float(r[2]), r[3]) for r in _read_list(assoc)]
    else:
        rgb, depth = os.path.join(folder, 'rgb.txt'), os.path.join(folder, 'depth.txt')
        if not (os.path.exists(rgb) and os.path.exists(depth)):
            raise FileNotFoundError('%s is not a TUM RGB-D sequence: it needs associations.txt '
                                    'or rgb.txt and depth.txt' % folder)
        rows = associate(_read_list(rgb), _read_list(depth))
    frames = [Frame(t, os.path.join(folder, r), td, os.path.join(folder, d)) for t, r, td, d in rows]
    frames.sort(key=lambda f: f.stamp)
    return frames


class Trajectory:
    """Ground-truth poses, interpolated (linear position, slerp orientation)."""

    def __init__(self, stamps, positions, quaternions):
        order = np.argsort(stamps)
        self.stamps = np.asarray(stamps, float)[order]
        self.positions = np.asarray(positions, float)[order]
        self.quaternions = np.asarray(quaternions, float)[order]   # x y z w

    @classmethod
    def load(cls, path):
        rows = np.array(_read_list(path), dtype=float)
        return cls(rows[:, 0], rows[:, 1:4], rows[:, 4:8])

    def pose_at(self, t, max_gap=0.1):
        """(position, quaternion xyzw) at time t, or None outside the trajectory
        or across a gap longer than ``max_gap`` seconds."""
        i = int(np.searchsorted(self.stamps, t))
        if i == 0 or i >= len(self.stamps):
            if i < len(self.stamps) and abs(self.stamps[i] - t) < 1e-9:
                return self.positions[i].copy(), self.quaternions[i].copy()
            return None
        t0, t1 = self.stamps[i - 1], self.stamps[i]
        if t1 - t0 > max_gap:
            return None
        a = (t - t0) / (t1 - t0)
        p = (1 - a) * self.positions[i - 1] + a * self.positions[i]
        q = slerp(self.quaternions[i - 1], self.quaternions[i], a)
        return p, q


def load_rgb(path):
    """RGB uint8 (H, W, 3) of a colour frame."""
    import cv2
    bgr = cv2.imread(path, cv2.IMREAD_COLOR)
    if bgr is None:
        raise IOError('cannot read image %s' % path)
    return np.ascontiguousarray(bgr[:, :, ::-1])


def load_depth(path, depth_scale=TUM_DEPTH_SCALE):
    """Depth in metres (H, W) float32 (PNG value / ``depth_scale``), NaN where the sensor
    measured nothing."""
    import cv2
    raw = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise IOError('cannot read depth image %s' % path)
    depth = raw.astype(np.float32) / np.float32(depth_scale)
    depth[raw == 0] = np.nan
    return depth
