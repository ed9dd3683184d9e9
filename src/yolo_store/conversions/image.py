"""sensor_msgs/Image <-> numpy without cv_bridge (no rospy)."""
import numpy as np
from sensor_msgs.msg import Image

# encoding -> (channels, dtype, channel order to get RGB)
COLOR_ENCODINGS = {
    'rgb8': (3, np.uint8, (0, 1, 2)),
    'bgr8': (3, np.uint8, (2, 1, 0)),
    'rgba8': (4, np.uint8, (0, 1, 2)),
    'bgra8': (4, np.uint8, (2, 1, 0)),
}
DEPTH_ENCODINGS = {
    '16UC1': np.uint16,
    'mono16': np.uint16,
    '32FC1': np.float32,
}


class ImageError(ValueError):
    """An image message that cannot be converted; the text says what is wrong."""


def _plane(msg, channels, dtype):
    itemsize = np.dtype(dtype).itemsize
    if msg.height == 0 or msg.width == 0:
        raise ImageError('image is empty (%dx%d)' % (msg.width, msg.height))
    if msg.step < msg.width * channels * itemsize:
        raise ImageError('image step %d is smaller than width %d x %d bytes per pixel'
                         % (msg.step, msg.width, channels * itemsize))
    if len(msg.data) < msg.step * msg.height:
        raise ImageError('image data has %d bytes, expected step %d x height %d = %d'
                         % (len(msg.data), msg.step, msg.height, msg.step * msg.height))
    order = '>' if msg.is_bigendian else '<'
    rows = np.frombuffer(msg.data, dtype=np.uint8, count=msg.step * msg.height).reshape(msg.height, msg.step)
    return rows[:, :msg.width * channels * itemsize].view(np.dtype(dtype).newbyteorder(order)) \
        .reshape(msg.height, msg.width, channels)


def image_to_rgb(msg):
    """RGB uint8 array (H, W, 3) of a colour image; ImageError for other encodings."""
    enc = COLOR_ENCODINGS.get(msg.encoding)
    if enc is None:
        raise ImageError('unsupported image encoding "%s" (supported: %s)'
                         % (msg.encoding, ', '.join(sorted(COLOR_ENCODINGS))))
    channels, dtype, order = enc
    return np.ascontiguousarray(_plane(msg, channels, dtype)[:, :, order])


def image_to_depth(msg, depth_scale=0.001):
    """Depth in metres (H, W) float32, NaN where there is no measurement.

    ``depth_scale`` converts integer encodings (16UC1 millimetres on ROS cameras).
    """
    dtype = DEPTH_ENCODINGS.get(msg.encoding)
    if dtype is None:
        raise ImageError('unsupported depth encoding "%s" (supported: %s)'
                         % (msg.encoding, ', '.join(sorted(DEPTH_ENCODINGS))))
    raw = _plane(msg, 1, dtype)[:, :, 0]
    if dtype == np.float32:
        depth = raw.astype(np.float32)
        depth[~np.isfinite(depth) | (depth <= 0)] = np.nan
    else:
        depth = raw.astype(np.float32) * np.float32(depth_scale)
        depth[raw == 0] = np.nan
    return depth


def rgb_to_image(rgb, header=None, encoding='rgb8'):
    """sensor_msgs/Image of an RGB uint8 array (H, W, 3); encoding rgb8 or bgr8."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ImageError('expected an (H, W, 3) uint8 array, got %s %s' % (rgb.shape, rgb.dtype))
    data = rgb if encoding == 'rgb8' else rgb[:, :, ::-1]
    if encoding not in ('rgb8', 'bgr8'):
        raise ImageError('rgb_to_image writes rgb8 or bgr8, not "%s"' % encoding)
    msg = Image()
    if header is not None:
        msg.header = header
    msg.height, msg.width = rgb.shape[:2]
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = msg.width * 3
    msg.data = np.ascontiguousarray(data).tobytes()
    return msg


def depth_to_image(depth_m, header=None):
    """sensor_msgs/Image (32FC1, metres, NaN = no measurement) of a depth array."""
    depth = np.ascontiguousarray(depth_m, dtype=np.float32)
    msg = Image()
    if header is not None:
        msg.header = header
    msg.height, msg.width = depth.shape
    msg.encoding = '32FC1'
    msg.is_bigendian = 0
    msg.step = msg.width * 4
    msg.data = depth.tobytes()
    return msg
