"""Darknet ``.cfg`` + ``.weights`` -> ONNX (numpy and onnx only); the tests compare it
with Debian's ``libdarknet.so`` (``test/darknet_reference.py``).

Supported sections: ``[net]``, ``[convolutional]`` (batch norm folded into the
weights; leaky, linear, mish, relu, logistic, swish; grouped), ``[maxpool]``
(darknet's asymmetric padding, e.g. the stride-1 size-2 pool of the tiny
models), ``[route]`` (with ``groups``/``group_id``), ``[upsample]``,
``[shortcut]``, ``[dropout]``, ``[yolo]`` and ``[region]``. That covers
YOLOv2-tiny, YOLOv3, YOLOv3-tiny, YOLOv3-SPP and YOLOv4-tiny. ``LAYERS`` maps each
section type to the small function that converts it; a new layer type is one entry.

The graph takes ``images`` (1x3xHxW float32 RGB in [0, 1], H and W any
multiple of the largest stride) and returns each detection head's raw
convolution output; decoding lives in ``yolo_store.detection.detector`` and reads the
head parameters (anchors, masks, classes, scale_x_y, stride) from the model
metadata key ``darknet_heads``.

    python3 -m yolo_store.detection.darknet model.cfg model.weights model.onnx [--names coco.names]
"""
import argparse
import hashlib
import json
import os
import sys

import numpy as np

from yolo_store.detection.labels import read_names

INPUT_NAME = 'images'
HEADS_KEY = 'darknet_heads'
NAMES_KEY = 'names'
OPSET = 13
IR_VERSION = 8


class DarknetError(ValueError):
    """A cfg or weights file that cannot be converted; the text says what is wrong."""


# --- cfg parsing -----------------------------------------------------------------------------

def parse_cfg(path):
    """List of (section_type, {key: value str}) in file order, with the line of each section."""
    sections = []
    try:
        with open(path) as f:
            lines = f.readlines()
    except OSError as e:
        raise DarknetError('cannot read cfg %s: %s' % (path, e))
    for lineno, raw in enumerate(lines, 1):
        line = raw.split('#', 1)[0].strip()
        if not line or line.startswith(';'):
            continue
        if line.startswith('['):
            if not line.endswith(']'):
                raise DarknetError('%s:%d: malformed section header %r' % (path, lineno, line))
            sections.append((line[1:-1].strip().lower(), {'__line__': lineno}))
        elif '=' in line:
            if not sections:
                raise DarknetError('%s:%d: option outside of a section' % (path, lineno))
            key, value = line.split('=', 1)
            sections[-1][1][key.strip()] = value.strip()
        else:
            raise DarknetError('%s:%d: cannot parse %r' % (path, lineno, line))
    if not sections or sections[0][0] not in ('net', 'network'):
        raise DarknetError('%s: the first section must be [net]' % path)
    return sections


def option_int(opts, key, default=None):
    if key not in opts:
        if default is None:
            raise DarknetError('line %d: missing option %s' % (opts['__line__'], key))
        return default
    try:
        return int(opts[key])
    except ValueError:
        raise DarknetError('line %d: %s=%r is not an integer' % (opts['__line__'], key, opts[key]))


def _float(opts, key, default):
    try:
        return float(opts.get(key, default))
    except ValueError:
        raise DarknetError('line %d: %s=%r is not a number' % (opts['__line__'], key, opts[key]))


def _ints(opts, key):
    return [int(v) for v in opts.get(key, '').split(',') if v.strip()]


def _floats(opts, key):
    return [float(v) for v in opts.get(key, '').split(',') if v.strip()]


# --- weights -----------------------------------------------------------------------------------

def _weights_header_size(path):
    with open(path, 'rb') as f:
        head = f.read(12)
    if len(head) < 12:
        raise DarknetError('%s is too short to be a darknet weights file' % path)
    major, minor, _revision = np.frombuffer(head, dtype='<i4')
    # Darknet stores "images seen" as 64 bit from version 0.2 on.
    wide = (major * 10 + minor) >= 2 and major < 1000 and minor < 1000
    return 12 + (8 if wide else 4)


def _conv_param_count(filters, channels, size, groups, batch_normalize):
    count = filters + filters * (channels // groups) * size * size
    if batch_normalize:
        count += 3 * filters
    return count


# --- graph building ----------------------------------------------------------------------------

class _Graph:
    def __init__(self):
        from onnx import helper, numpy_helper
        self.helper, self.numpy_helper = helper, numpy_helper
        self.nodes, self.inits = [], []
        self._n = 0

    def name(self, stem):
        self._n += 1
        return '%s_%d' % (stem, self._n)

    def const(self, stem, array):
        name = self.name(stem)
        self.inits.append(self.numpy_helper.from_array(np.ascontiguousarray(array), name))
        return name

    def op(self, op_type, inputs, stem=None, **attrs):
        out = self.name(stem or op_type.lower())
        self.nodes.append(self.helper.make_node(op_type, inputs, [out], name=out, **attrs))
        return out

    def activation(self, x, kind, where):
        if kind == 'linear':
            return x
        if kind == 'leaky':
            return self.op('LeakyRelu', [x], alpha=0.1)
        if kind == 'relu':
            return self.op('Relu', [x])
        if kind == 'logistic':
            return self.op('Sigmoid', [x])
        if kind == 'mish':  # x * tanh(softplus(x)); Mish as one op needs opset 18
            return self.op('Mul', [x, self.op('Tanh', [self.op('Softplus', [x])])], stem='mish')
        if kind == 'swish':
            return self.op('Mul', [x, self.op('Sigmoid', [x])], stem='swish')
        raise DarknetError('%s: unsupported activation %r' % (where, kind))


class _Build:
    """The state one layer function reads and advances: the graph, the weights still to
    read, every layer's (tensor, channels, stride) so far and the detection heads."""

    def __init__(self, cfg_path, weights_path, in_channels):
        if not os.path.isfile(weights_path):
            raise DarknetError('weights file %s does not exist' % weights_path)
        self.cfg_path, self.weights_path = cfg_path, weights_path
        self.header = _weights_header_size(weights_path)
        self.values = np.fromfile(weights_path, dtype='<f4', offset=self.header)
        self.extra_bytes = (os.path.getsize(weights_path) - self.header) % 4
        self.pos = 0
        self.g = _Graph()
        self.layers = []     # per darknet layer: (tensor name, channels, stride)
        self.heads = []
        self.x, self.channels, self.stride = INPUT_NAME, in_channels, 1
        self.index, self.where = -1, ''

    def take(self, n, what):
        if self.pos + n > self.values.size:
            raise DarknetError(
                '%s does not match %s: %s needs values up to %d but the file holds only %d '
                'after its %d-byte header (are cfg and weights from the same model?)'
                % (self.weights_path, self.cfg_path, what, self.pos + n, self.values.size, self.header))
        out = self.values[self.pos:self.pos + n]
        self.pos += n
        return out

    def layer_ref(self, v):
        ref = self.index + v if v < 0 else v
        if not 0 <= ref < self.index:
            raise DarknetError('%s: refers to layer %d, which does not exist before it' % (self.where, v))
        return self.layers[ref]


def _convolutional(b, opts):
    g, where, channels = b.g, b.where, b.channels
    filters = option_int(opts, 'filters', 1)
    size = option_int(opts, 'size', 1)
    conv_stride = option_int(opts, 'stride', 1)
    groups = option_int(opts, 'groups', 1)
    pad = size // 2 if option_int(opts, 'pad', 0) else option_int(opts, 'padding', 0)
    bn = option_int(opts, 'batch_normalize', 0)
    if channels % groups or filters % groups:
        raise DarknetError('%s: %d channels / %d filters not divisible by groups=%d'
                           % (where, channels, filters, groups))
    biases = b.take(filters, where + ' biases')
    if bn:
        scales = b.take(filters, where + ' scales')
        mean = b.take(filters, where + ' rolling mean')
        var = b.take(filters, where + ' rolling variance')
    weights = b.take(filters * (channels // groups) * size * size, where + ' weights')
    w = weights.reshape(filters, channels // groups, size, size).astype(np.float32)
    if bn and (var < 0).any():
        raise DarknetError('%s does not match %s: %s has negative rolling variances '
                           '(are cfg and weights from the same model?)' % (b.weights_path, b.cfg_path, where))
    if bn:  # darknet: scale * (x - mean) / (sqrt(var) + 1e-6) + bias
        factor = scales / (np.sqrt(var) + np.float32(1e-6))
        w = w * factor[:, None, None, None]
        bias = biases - mean * factor
    else:
        bias = biases
    x = g.op('Conv', [b.x, g.const('w', w.astype(np.float32)), g.const('b', bias.astype(np.float32))],
             kernel_shape=[size, size], strides=[conv_stride, conv_stride],
             pads=[pad] * 4, group=groups)
    b.x = g.activation(x, opts.get('activation', 'logistic'), where)
    b.channels, b.stride = filters, b.stride * conv_stride


def _maxpool(b, opts):
    size = option_int(opts, 'size', 1)
    pool_stride = option_int(opts, 'stride', 1)
    padding = option_int(opts, 'padding', size - 1)
    # Darknet pads padding//2 before and the rest after; cells outside are ignored,
    # which is what ONNX MaxPool does with its pads.
    begin, end = padding // 2, padding - padding // 2
    b.x = b.g.op('MaxPool', [b.x], kernel_shape=[size, size], strides=[pool_stride, pool_stride],
                 pads=[begin, begin, end, end])
    b.stride *= pool_stride


def _route(b, opts):
    g, where = b.g, b.where
    refs = [b.layer_ref(v) for v in _ints(opts, 'layers')]
    if not refs:
        raise DarknetError('%s: route without layers' % where)
    groups = option_int(opts, 'groups', 1)
    group_id = option_int(opts, 'group_id', 0)
    if not 0 <= group_id < groups:
        raise DarknetError('%s: group_id=%d outside groups=%d' % (where, group_id, groups))
    if len({r[2] for r in refs}) != 1:
        raise DarknetError('%s: routed layers have different resolutions' % where)
    parts, channels = [], 0
    for name, c, _s in refs:
        if groups > 1:
            if c % groups:
                raise DarknetError('%s: %d channels not divisible by groups=%d' % (where, c, groups))
            part = c // groups
            name = g.op('Slice', [name, g.const('start', np.array([part * group_id], np.int64)),
                                  g.const('end', np.array([part * (group_id + 1)], np.int64)),
                                  g.const('axis', np.array([1], np.int64))])
            c = part
        parts.append(name)
        channels += c
    b.x = parts[0] if len(parts) == 1 else g.op('Concat', parts, axis=1)
    b.channels, b.stride = channels, refs[0][2]


def _upsample(b, opts):
    factor = option_int(opts, 'stride', 2)
    scales = b.g.const('scales', np.array([1, 1, factor, factor], np.float32))
    b.x = b.g.op('Resize', [b.x, '', scales], mode='nearest',
                 coordinate_transformation_mode='asymmetric', nearest_mode='floor')
    if b.stride % factor:
        raise DarknetError('%s: upsampling by %d below stride %d' % (b.where, factor, b.stride))
    b.stride //= factor


def _shortcut(b, opts):
    refs = [b.layer_ref(v) for v in _ints(opts, 'from')]
    if len(refs) != 1:
        raise DarknetError('%s: shortcut needs exactly one "from" layer' % b.where)
    name, c, s = refs[0]
    if c != b.channels or s != b.stride:
        raise DarknetError('%s: shortcut from a layer with %d channels at stride %d onto %d at %d'
                           % (b.where, c, s, b.channels, b.stride))
    b.x = b.g.activation(b.g.op('Add', [b.x, name]), opts.get('activation', 'linear'), b.where)


def _dropout(b, opts):
    pass  # inference: the identity


def _anchors(b, opts):
    anchors = _floats(opts, 'anchors')
    if len(anchors) % 2:
        raise DarknetError('%s: odd number of anchor values' % b.where)
    return [anchors[i:i + 2] for i in range(0, len(anchors), 2)]


def _yolo_anchors(b, opts):
    anchors = _anchors(b, opts)
    mask = _ints(opts, 'mask') or list(range(option_int(opts, 'num', len(anchors))))
    if any(m >= len(anchors) for m in mask):
        raise DarknetError('%s: mask %s refers to missing anchors' % (b.where, mask))
    if option_int(opts, 'new_coords', 0):
        raise DarknetError('%s: new_coords=1 (scaled YOLOv4) is not supported' % b.where)
    return [anchors[m] for m in mask]


def _region_anchors(b, opts):
    anchors = _anchors(b, opts)
    if option_int(opts, 'coords', 4) != 4:
        raise DarknetError('%s: only coords=4 is supported' % b.where)
    return anchors[:option_int(opts, 'num', len(anchors))]


def _head(kind, anchors_of):
    """The layer function of a detection head of ``kind``; decoding reads its metadata."""
    def layer(b, opts):
        classes = option_int(opts, 'classes', 20)
        head_anchors = anchors_of(b, opts)
        if b.channels != len(head_anchors) * (5 + classes):
            raise DarknetError('%s: the layer before has %d channels, %d anchors x (5 + %d classes) = %d expected'
                               % (b.where, b.channels, len(head_anchors), classes,
                                  len(head_anchors) * (5 + classes)))
        b.x = b.g.op('Identity', [b.x], stem='head')
        b.heads.append({'type': kind, 'output': b.x, 'anchors': head_anchors, 'classes': classes,
                        'stride': b.stride, 'scale_x_y': _float(opts, 'scale_x_y', 1.0),
                        'softmax': bool(option_int(opts, 'softmax', 0))})
    return layer


# Section type -> function(build, options) that adds the layer's nodes and sets the
# build's current tensor, channels and stride.
LAYERS = {
    'convolutional': _convolutional, 'conv': _convolutional,
    'maxpool': _maxpool, 'max': _maxpool,
    'route': _route,
    'upsample': _upsample,
    'shortcut': _shortcut,
    'dropout': _dropout,
    'yolo': _head('yolo', _yolo_anchors),
    'region': _head('region', _region_anchors),
}


def convert(cfg_path, weights_path, names=None):
    """ONNX ModelProto of a darknet cfg + weights pair.

    Raises DarknetError when the weights file does not hold exactly the number of
    values the cfg needs (a mismatched pair would otherwise give a wrong model).
    """
    import onnx
    from onnx import TensorProto, helper

    sections = parse_cfg(cfg_path)
    net = sections[0][1]
    in_channels = option_int(net, 'channels', 3)
    b = _Build(cfg_path, weights_path, in_channels)
    for index, (kind, opts) in enumerate(sections[1:]):
        b.index = index
        b.where = '%s:%d [%s] (layer %d)' % (os.path.basename(cfg_path), opts['__line__'], kind, index)
        layer = LAYERS.get(kind)
        if layer is None:
            raise DarknetError('%s: unsupported section [%s]' % (b.where, kind))
        layer(b, opts)
        b.layers.append((b.x, b.channels, b.stride))

    if b.pos != b.values.size or b.extra_bytes:
        raise DarknetError(
            '%s does not match %s: the cfg uses %d weight values but the file holds %d (+%d stray bytes) '
            'after its %d-byte header (are cfg and weights from the same model?)'
            % (weights_path, cfg_path, b.pos, b.values.size, b.extra_bytes, b.header))
    heads = b.heads
    if not heads:
        raise DarknetError('%s has no [yolo] or [region] layer' % cfg_path)

    graph = helper.make_graph(
        b.g.nodes, os.path.splitext(os.path.basename(cfg_path))[0],
        [helper.make_tensor_value_info(INPUT_NAME, TensorProto.FLOAT, [1, in_channels, 'height', 'width'])],
        [helper.make_tensor_value_info(h['output'], TensorProto.FLOAT,
                                       [1, len(h['anchors']) * (5 + h['classes']), None, None]) for h in heads],
        b.g.inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid('', OPSET)],
                              producer_name='yolo_store.detection.darknet')
    model.ir_version = IR_VERSION
    meta = {HEADS_KEY: json.dumps(heads),
            'darknet_cfg': os.path.basename(cfg_path),
            'darknet_input_size': '%dx%d' % (option_int(net, 'width', 416), option_int(net, 'height', 416)),
            'weights_sha256': sha256_of(weights_path)}
    if names is not None:
        meta[NAMES_KEY] = json.dumps(list(names))
    for key, value in meta.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.checker.check_model(model)
    return model


def sha256_of(path):
    digest = hashlib.sha256()
    with open(path, 'rb') as f:
        for block in iter(lambda: f.read(1 << 20), b''):
            digest.update(block)
    return digest.hexdigest()


def _conv_layouts(cfg_path):
    """(filters, in_channels, size, groups, batch_normalize) of each convolution, in file order."""
    sections = parse_cfg(cfg_path)
    current = option_int(sections[0][1], 'channels', 3)
    outs, convs = [], []
    for index, (kind, opts) in enumerate(sections[1:]):
        if kind in ('convolutional', 'conv'):
            f = option_int(opts, 'filters', 1)
            convs.append((f, current, option_int(opts, 'size', 1), option_int(opts, 'groups', 1),
                          option_int(opts, 'batch_normalize', 0)))
            current = f
        elif kind == 'route':
            groups = option_int(opts, 'groups', 1)
            current = sum(outs[v + index if v < 0 else v] // groups for v in _ints(opts, 'layers'))
        outs.append(current)
    return convs


def expected_weight_count(cfg_path):
    """Number of float32 values a weights file for this cfg must hold after its header."""
    return sum(_conv_param_count(*layout) for layout in _conv_layouts(cfg_path))


def write_random_weights(cfg_path, weights_path, seed=0, extra_values=0):
    """A darknet weights file of random values in the layout the cfg expects (for tests).

    Weights are scaled by fan-in and batch-norm statistics are near identity, so the
    activations of a deep random network stay finite.
    """
    rng = np.random.default_rng(seed)
    parts = []
    for filters, channels, size, groups, bn in _conv_layouts(cfg_path):
        fan_in = channels // groups * size * size
        parts.append(rng.normal(0, 0.1, filters))                        # biases
        if bn:
            parts.append(rng.uniform(0.5, 1.5, filters))                 # scales
            parts.append(rng.normal(0, 0.1, filters))                    # rolling mean
            parts.append(rng.uniform(0.5, 1.5, filters))                 # rolling variance
        parts.append(rng.normal(0, 1.0 / np.sqrt(fan_in), filters * fan_in))
    parts.append(rng.normal(0, 1, extra_values))
    with open(weights_path, 'wb') as f:
        np.array([0, 2, 0], '<i4').tofile(f)
        np.array([0], '<u8').tofile(f)
        np.concatenate(parts).astype('<f4').tofile(f)


def save(model, path):
    import onnx
    tmp = path + '.tmp'
    onnx.save(model, tmp)
    os.replace(tmp, path)


def main(argv=None):
    parser = argparse.ArgumentParser(description='Convert a darknet cfg + weights pair to ONNX.')
    parser.add_argument('cfg')
    parser.add_argument('weights')
    parser.add_argument('onnx')
    parser.add_argument('--names', help='class names file to store in the model metadata')
    args = parser.parse_args(argv)
    try:
        names = read_names(args.names) if args.names else None
        model = convert(args.cfg, args.weights, names)
    except (DarknetError, OSError) as e:
        sys.stderr.write('error: %s\n' % e)
        return 1
    save(model, args.onnx)
    print('wrote %s' % args.onnx)
    return 0


if __name__ == '__main__':
    sys.exit(main())
