"""Organized sensor_msgs/PointCloud2 <-> numpy, vectorized (no rospy).

A 640x480 cloud is read with one ``np.frombuffer`` and strided views on the
field offsets (well under a millisecond), never point by point.
"""
import numpy as np
from sensor_msgs.msg import PointCloud2, PointField

_DTYPES = {
    PointField.INT8: np.int8, PointField.UINT8: np.uint8,
    PointField.INT16: np.int16, PointField.UINT16: np.uint16,
    PointField.INT32: np.int32, PointField.UINT32: np.uint32,
    PointField.FLOAT32: np.float32, PointField.FLOAT64: np.float64,
}


class CloudError(ValueError):
    """A cloud that cannot be used; the text says what is wrong with it."""


def _field(fields, name):
    for f in fields:
        if f.name == name:
            return f
    return None


def cloud_to_arrays(msg, need_color=True):
    """(xyz, rgb) of an organized cloud.

    xyz: float32 (H, W, 3), NaN where there is no point; rgb: uint8 (H, W, 3) or
    None when ``need_color`` is False and the cloud has no colour field.
    Raises CloudError naming the problem for unorganized clouds, missing fields
    or inconsistent sizes.
    """
    h, w, step = msg.height, msg.width, msg.point_step
    if h <= 1:
        raise CloudError('cloud is unorganized (height %d, width %d): an organized '
                         'RGB-D cloud (height > 1) is needed to match image pixels' % (h, w))
    if w == 0:
        raise CloudError('cloud has width 0')
    offsets = {}
    for name in ('x', 'y', 'z'):
        f = _field(msg.fields, name)
        if f is None:
            raise CloudError('cloud has no "%s" field (fields: %s)' % (name, ', '.join(x.name for x in msg.fields)))
        if f.datatype != PointField.FLOAT32:
            raise CloudError('cloud field "%s" has datatype %d, expected FLOAT32' % (name, f.datatype))
        offsets[name] = f.offset
    color = _field(msg.fields, 'rgb') or _field(msg.fields, 'rgba')
    if color is None and need_color:
        raise CloudError('cloud has no "rgb" or "rgba" field (fields: %s)' % ', '.join(x.name for x in msg.fields))
    largest = max(list(offsets.values()) + ([color.offset] if color else [])) + 4
    if step < largest:
        raise CloudError('cloud point_step %d is too small for its field offsets (need >= %d)' % (step, largest))
    if msg.row_step < w * step:
        raise CloudError('cloud row_step %d is smaller than width %d x point_step %d' % (msg.row_step, w, step))
    if len(msg.data) < msg.row_step * h:
        raise CloudError('cloud data has %d bytes, expected row_step %d x height %d = %d'
                         % (len(msg.data), msg.row_step, h, msg.row_step * h))

    order = '>' if msg.is_bigendian else '<'
    aligned = step % 4 == 0 and msg.row_step % 4 == 0 and all(o % 4 == 0 for o in offsets.values()) \
        and (color is None or color.offset % 4 == 0)
    if aligned:
        # Fast path (every driver's layout): one float32 view of the buffer, one
        # gather of the three coordinates, the colour bytes read directly.
        words = np.frombuffer(msg.data, dtype=np.dtype(np.float32).newbyteorder(order),
                              count=msg.row_step * h // 4).reshape(h, msg.row_step // 4)
        words = words[:, :w * step // 4].reshape(h, w, step // 4)
        idx = [offsets[n] // 4 for n in ('x', 'y', 'z')]
        xyz = np.empty((h, w, 3), np.float32)
        for i, j in enumerate(idx):
            xyz[:, :, i] = words[:, :, j]
        rgb = None
        if color is not None:
            o = color.offset
            raw = np.frombuffer(msg.data, dtype=np.uint8, count=msg.row_step * h).reshape(h, msg.row_step)
            raw = raw[:, :w * step].reshape(h, w, step)
            # packed 0x00RRGGBB: little-endian bytes are B G R (A)
            rgb = np.empty((h, w, 3), np.uint8)
            for i, b in enumerate([o + 1, o + 2, o + 3] if msg.is_bigendian else [o + 2, o + 1, o]):
                rgb[:, :, i] = raw[:, :, b]
        return xyz, rgb
    raw = np.frombuffer(msg.data, dtype=np.uint8, count=msg.row_step * h).reshape(h, msg.row_step)
    raw = raw[:, :w * step].reshape(h, w, step)
    xyz = np.empty((h, w, 3), np.float32)
    f32 = np.dtype(np.float32).newbyteorder(order)
    for i, name in enumerate(('x', 'y', 'z')):
        o = offsets[name]
        xyz[:, :, i] = raw[:, :, o:o + 4].copy().view(f32)[:, :, 0]
    rgb = None
    if color is not None:
        o = color.offset
        packed = raw[:, :, o:o + 4].copy().view(np.dtype(np.uint32).newbyteorder(order))[:, :, 0]
        rgb = np.empty((h, w, 3), np.uint8)
        rgb[:, :, 0] = (packed >> 16) & 0xFF
        rgb[:, :, 1] = (packed >> 8) & 0xFF
        rgb[:, :, 2] = packed & 0xFF
    return xyz, rgb


def arrays_to_cloud(xyz, rgb, header=None):
    """Organized PointCloud2 with fields x y z rgb (float32 x3 + packed colour), as an
    OpenNI/Xtion driver publishes it: point_step 16, NaN where there is no point."""
    xyz = np.asarray(xyz, np.float32)
    h, w = xyz.shape[:2]
    rgb = np.asarray(rgb, np.uint8)
    if rgb.shape != (h, w, 3) or xyz.shape != (h, w, 3):
        raise CloudError('xyz %s and rgb %s must both be (H, W, 3)' % (xyz.shape, rgb.shape))
    buf = np.empty((h, w, 4), np.float32)
    buf[:, :, :3] = xyz
    packed = (rgb[:, :, 0].astype(np.uint32) << 16) | (rgb[:, :, 1].astype(np.uint32) << 8) | rgb[:, :, 2]
    buf.view(np.uint32)[:, :, 3] = packed
    msg = PointCloud2()
    if header is not None:
        msg.header = header
    msg.height, msg.width = h, w
    msg.fields = [PointField('x', 0, PointField.FLOAT32, 1), PointField('y', 4, PointField.FLOAT32, 1),
                  PointField('z', 8, PointField.FLOAT32, 1), PointField('rgb', 12, PointField.FLOAT32, 1)]
    msg.is_bigendian = False
    msg.point_step = 16
    msg.row_step = 16 * w
    msg.is_dense = False
    msg.data = buf.tobytes()
    return msg


def depth_to_xyz(depth_m, fx, fy, cx, cy):
    """Back-project a depth image (metres, NaN or 0 = none) to an organized (H, W, 3)
    cloud in the camera's optical frame (x right, y down, z forward)."""
    depth = np.asarray(depth_m, np.float32)
    h, w = depth.shape
    z = np.where(depth > 0, depth, np.nan).astype(np.float32)
    u = np.arange(w, dtype=np.float32)
    v = np.arange(h, dtype=np.float32)
    xyz = np.empty((h, w, 3), np.float32)
    xyz[:, :, 0] = (u[None, :] - cx) / fx * z
    xyz[:, :, 1] = (v[:, None] - cy) / fy * z
    xyz[:, :, 2] = z
    return xyz


def limit_range(xyz, max_range):
    """Mask of the usable points of an organized cloud, the others set NaN in place.

    xyz: float32 (H, W, 3) in the sensor's frame (origin = the camera).  A point is
    usable when it is finite and at most ``max_range`` m from the camera; every other
    point is set to NaN in ``xyz``, so nothing after this sees it.  Returns (valid,
    absurd, far): the (H, W) bool mask, the number of points with an infinite or absurd
    coordinate (one whose square overflows float32, beyond about 1.8e19 m), and the
    number of other finite points farther than ``max_range``.  Vectorized: squares of
    NaN stay NaN, of inf or huge values are inf, so one comparison does both checks
    (about 1 ms for 640 x 480 points, 0.5 ms more than the finite check alone).
    """
    with np.errstate(over='ignore', invalid='ignore'):
        r2 = np.square(np.float32(max_range))
        if not (max_range > 0 and np.isfinite(r2)):
            raise ValueError('max_range must be a positive number of metres, not %r' % (max_range,))
        x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
        d2 = np.square(x)
        d2 += np.square(y)
        d2 += np.square(z)
        valid = d2 <= r2
    masked = d2.size - np.count_nonzero(valid) - np.count_nonzero(np.isnan(d2))
    if not masked:
        return valid, 0, 0
    absurd = int(np.count_nonzero(np.isinf(d2)))
    xyz[~valid] = np.nan
    return valid, absurd, int(masked) - absurd
