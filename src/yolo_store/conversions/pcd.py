"""Reader of Point Cloud Library PCD v0.7 files (no rospy).

Supports ``DATA ascii``, ``binary`` and ``binary_compressed`` (LZF, as PCL
writes it: the points are stored field by field, then LZF-compressed).  An
organized cloud (HEIGHT > 1) comes back as (H, W, 3) float32 xyz with NaN where
there is no point and (H, W, 3) uint8 rgb, the same arrays
``yolo_store.conversions.cloud.cloud_to_arrays`` gives for a PointCloud2.
"""
import struct
from dataclasses import dataclass, field

import numpy as np

_TYPES = {('F', 4): np.float32, ('F', 8): np.float64,
          ('U', 1): np.uint8, ('U', 2): np.uint16, ('U', 4): np.uint32, ('U', 8): np.uint64,
          ('I', 1): np.int8, ('I', 2): np.int16, ('I', 4): np.int32, ('I', 8): np.int64}


class PcdError(ValueError):
    """A file that is not a readable PCD; the text says what is wrong."""


@dataclass
class PcdHeader:
    fields: list
    sizes: list
    types: list
    counts: list
    width: int
    height: int
    points: int
    data: str
    viewpoint: list = field(default_factory=lambda: [0, 0, 0, 1, 0, 0, 0])

    def dtype(self):
        parts = []
        for name, size, typ, count in zip(self.fields, self.sizes, self.types, self.counts):
            key = (typ, size)
            if key not in _TYPES:
                raise PcdError('PCD field "%s" has unsupported TYPE %s SIZE %d' % (name, typ, size))
            dt = np.dtype(_TYPES[key]).newbyteorder('<')
            parts.append((name, dt) if count == 1 else (name, dt, (count,)))
        return np.dtype(parts)


def lzf_decompress(data, out_size):
    """Decompress an LZF block (liblzf format, as PCL's binary_compressed uses)."""
    src = memoryview(data)
    out = bytearray(out_size)
    ip, op, n = 0, 0, len(src)
    while ip < n:
        ctrl = src[ip]
        ip += 1
        if ctrl < 32:                      # literal run of ctrl + 1 bytes
            length = ctrl + 1
            if op + length > out_size or ip + length > n:
                raise PcdError('corrupt LZF data: literal run past the end')
            out[op:op + length] = src[ip:ip + length]
            ip += length
            op += length
        else:                              # back reference
            length = ctrl >> 5
            if length == 7:
                length += src[ip]
                ip += 1
            ref = op - ((ctrl & 0x1F) << 8) - src[ip] - 1
            ip += 1
            length += 2
            if ref < 0 or op + length > out_size:
                raise PcdError('corrupt LZF data: back reference outside the output')
            dist = op - ref
            if dist >= length:
                out[op:op + length] = out[ref:ref + length]
            else:                          # overlapping copy repeats the last `dist` bytes
                pattern = bytes(out[ref:op])
                reps = -(-length // dist)
                out[op:op + length] = (pattern * reps)[:length]
            op += length
    if op != out_size:
        raise PcdError('corrupt LZF data: %d bytes decompressed, header says %d' % (op, out_size))
    return bytes(out)


def _parse_header(f):
    values = {}
    order = ('VERSION', 'FIELDS', 'SIZE', 'TYPE', 'COUNT', 'WIDTH', 'HEIGHT', 'VIEWPOINT', 'POINTS', 'DATA')
    while True:
        line = f.readline()
        if not line:
            raise PcdError('PCD header ends before its DATA line')
        text = line.decode('ascii', errors='replace').strip()
        if not text or text.startswith('#'):
            continue
        key, _, rest = text.partition(' ')
        key = key.upper()
        if key in order:
            values[key] = rest.split()
        if key == 'DATA':
            break
    for key in ('FIELDS', 'SIZE', 'TYPE', 'WIDTH', 'HEIGHT', 'POINTS'):
        if key not in values and not (key == 'POINTS' and 'WIDTH' in values):
            raise PcdError('PCD header has no %s line' % key)
    fields = values['FIELDS']
    counts = [int(c) for c in values.get('COUNT', ['1'] * len(fields))]
    header = PcdHeader(fields=fields, sizes=[int(s) for s in values['SIZE']], types=values['TYPE'],
                       counts=counts, width=int(values['WIDTH'][0]), height=int(values['HEIGHT'][0]),
                       points=int(values['POINTS'][0]), data=values['DATA'][0].lower())
    if 'VIEWPOINT' in values:
        header.viewpoint = [float(v) for v in values['VIEWPOINT']]
    if not (len(header.sizes) == len(header.types) == len(header.counts) == len(fields)):
        raise PcdError('PCD header FIELDS/SIZE/TYPE/COUNT have different lengths')
    if header.width * header.height != header.points:
        raise PcdError('PCD header WIDTH %d x HEIGHT %d != POINTS %d' % (header.width, header.height, header.points))
    return header


def read_pcd(path):
    """(header, points) of a PCD file; points is a numpy structured array (POINTS,)."""
    with open(path, 'rb') as f:
        header = _parse_header(f)
        dtype = header.dtype()
        n = header.points
        if header.data == 'ascii':
            rows = np.loadtxt(f, dtype=np.float64, ndmin=2)
            if rows.shape[0] != n:
                raise PcdError('PCD ascii data has %d rows, header says %d' % (rows.shape[0], n))
            points = np.empty(n, dtype)
            col = 0
            for name, count in zip(header.fields, header.counts):
                points[name] = rows[:, col] if count == 1 else rows[:, col:col + count]
                col += count
        elif header.data == 'binary':
            raw = f.read(n * dtype.itemsize)
            if len(raw) != n * dtype.itemsize:
                raise PcdError('PCD binary data has %d bytes, expected %d' % (len(raw), n * dtype.itemsize))
            points = np.frombuffer(raw, dtype).copy()
        elif header.data == 'binary_compressed':
            sizes = f.read(8)
            if len(sizes) != 8:
                raise PcdError('PCD binary_compressed data has no size words')
            compressed_size, raw_size = struct.unpack('<II', sizes)
            if raw_size != n * dtype.itemsize:
                raise PcdError('PCD binary_compressed holds %d bytes, expected %d' % (raw_size, n * dtype.itemsize))
            raw = lzf_decompress(f.read(compressed_size), raw_size)
            # Stored field by field (all x, then all y, ...): gather into records.
            points = np.empty(n, dtype)
            offset = 0
            for name in header.fields:
                fdt = dtype.fields[name][0]
                nbytes = n * fdt.itemsize
                points[name] = np.frombuffer(raw, fdt.base, count=n * max(1, fdt.itemsize // fdt.base.itemsize),
                                             offset=offset).reshape((n,) + fdt.shape)
                offset += nbytes
        else:
            raise PcdError('PCD DATA "%s" is not supported (ascii, binary, binary_compressed)' % header.data)
    return header, points


def pcd_to_arrays(path):
    """(xyz, rgb) of an organized PCD file: (H, W, 3) float32 with NaN where there is
    no point, and (H, W, 3) uint8 (zeros when the file has no colour field)."""
    header, points = read_pcd(path)
    if header.height <= 1:
        raise PcdError('%s is unorganized (HEIGHT %d)' % (path, header.height))
    for name in ('x', 'y', 'z'):
        if name not in header.fields:
            raise PcdError('%s has no "%s" field' % (path, name))
    h, w = header.height, header.width
    xyz = np.stack([points['x'], points['y'], points['z']], axis=-1).astype(np.float32).reshape(h, w, 3)
    xyz[~np.isfinite(xyz).all(axis=-1)] = np.nan
    rgb = np.zeros((h, w, 3), np.uint8)
    color = 'rgb' if 'rgb' in header.fields else 'rgba' if 'rgba' in header.fields else None
    if color is not None:
        packed = np.ascontiguousarray(points[color]).view(np.uint32).reshape(h, w)
        rgb[:, :, 0] = (packed >> 16) & 0xFF
        rgb[:, :, 1] = (packed >> 8) & 0xFF
        rgb[:, :, 2] = packed & 0xFF
    return xyz, rgb
