"""Darknet cfg + weights -> ONNX: real YOLOv3-tiny weights, Debian's YOLOv2-tiny cfg
against libdarknet with random weights, YOLOv4-tiny (route groups, scale_x_y), its real
weights against OpenCV's darknet reader, and mismatched cfg/weights pairs."""
import json
import os

import numpy as np
import onnx
import onnxruntime as ort
import pytest

from yolo_store.detection import darknet
from yolo_store.detection.labels import read_names
from yolo_store.detection.models import models_dir as installed_models

import darknet_reference

DEBIAN_CFG = '/usr/share/darknet/cfg'
DEBIAN_DATA = '/usr/share/darknet/data'

# AlexeyAB's yolov4-tiny.cfg (training options left out); Debian's darknet predates it.
YOLOV4_TINY_CFG = """
[net]
batch=1
width=416
height=416
channels=3

[convolutional]
batch_normalize=1
filters=32
size=3
stride=2
pad=1
activation=leaky

[convolutional]
batch_normalize=1
filters=64
size=3
stride=2
pad=1
activation=leaky
""" + "".join("""
[convolutional]
batch_normalize=1
filters={c}
size=3
stride=1
pad=1
activation=leaky

[route]
layers=-1
groups=2
group_id=1

[convolutional]
batch_normalize=1
filters={h}
size=3
stride=1
pad=1
activation=leaky

[convolutional]
batch_normalize=1
filters={h}
size=3
stride=1
pad=1
activation=leaky

[route]
layers = -1,-2

[convolutional]
batch_normalize=1
filters={c}
size=1
stride=1
pad=1
activation=leaky

[route]
layers = -6,-1

[maxpool]
size=2
stride=2
""".format(c=c, h=c // 2) for c in (64, 128, 256)) + """
[convolutional]
batch_normalize=1
filters=512
size=3
stride=1
pad=1
activation=leaky

[convolutional]
batch_normalize=1
filters=256
size=1
stride=1
pad=1
activation=leaky

[convolutional]
batch_normalize=1
filters=512
size=3
stride=1
pad=1
activation=leaky

[convolutional]
size=1
stride=1
pad=1
filters=255
activation=linear

[yolo]
mask = 3,4,5
anchors = 10,14,  23,27,  37,58,  81,82,  135,169,  344,319
classes=80
num=6
scale_x_y = 1.05

[route]
layers = -4

[convolutional]
batch_normalize=1
filters=128
size=1
stride=1
pad=1
activation=leaky

[upsample]
stride=2

[route]
layers = -1, 23

[convolutional]
batch_normalize=1
filters=256
size=3
stride=1
pad=1
activation=leaky

[convolutional]
size=1
stride=1
pad=1
filters=255
activation=linear

[yolo]
mask = 1,2,3
anchors = 10,14,  23,27,  37,58,  81,82,  135,169,  344,319
classes=80
num=6
scale_x_y = 1.05
"""


def models_dir():
    path = installed_models()
    assert os.path.isfile(os.path.join(path, 'yolov3-tiny.onnx')), 'run make setup: no yolov3-tiny.onnx in %s' % path
    return path


def session(model, threads=1):
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    return ort.InferenceSession(model.SerializeToString(), opts, providers=['CPUExecutionProvider'])


def run(model, width, height, seed=0):
    x = np.random.default_rng(seed).uniform(0, 1, (1, 3, height, width)).astype(np.float32)
    sess = session(model)
    return x, sess.run(None, {darknet.INPUT_NAME: x})


def heads_of(model):
    return json.loads({p.key: p.value for p in model.metadata_props}[darknet.HEADS_KEY])


def test_yolov3_tiny_real_weights_convert_exactly():
    d = models_dir()
    cfg, weights = os.path.join(d, 'yolov3-tiny.cfg'), os.path.join(d, 'yolov3-tiny.weights')
    # the official file: 20-byte header, then exactly the values the cfg needs
    assert darknet.expected_weight_count(cfg) * 4 + 20 == os.path.getsize(weights) == 35434956
    model = darknet.convert(cfg, weights, names=read_names(os.path.join(d, 'coco.names')))
    meta = {p.key: p.value for p in model.metadata_props}
    assert meta['weights_sha256'].startswith('dccea06f')
    assert json.loads(meta['names'])[:3] == ['person', 'bicycle', 'car']
    heads = heads_of(model)
    assert [h['stride'] for h in heads] == [32, 16]
    assert heads[0]['anchors'] == [[81, 82], [135, 169], [344, 319]]
    assert heads[1]['anchors'] == [[10, 14], [23, 27], [37, 58]]
    _, (coarse, fine) = run(model, 416, 320)
    assert coarse.shape == (1, 255, 10, 13) and fine.shape == (1, 255, 20, 26)
    assert np.isfinite(coarse).all() and np.isfinite(fine).all()
    # the model written by setup is this conversion
    cached = onnx.load(os.path.join(d, 'yolov3-tiny.onnx'))
    assert heads_of(cached) == heads
    assert len(cached.graph.initializer) == len(model.graph.initializer)


def test_yolov2_tiny_random_weights_match_libdarknet(tmp_path):
    """Conv + folded batch norm, leaky, stride-1 size-2 maxpool, [region] head: the ONNX
    graph computes what darknet computes (random weights, 224x224 to keep darknet quick)."""
    cfg = os.path.join(DEBIAN_CFG, 'yolov2-tiny.cfg')
    weights = str(tmp_path / 'yolov2-tiny.weights')
    darknet.write_random_weights(cfg, weights, seed=1)
    model = darknet.convert(cfg, weights)
    head, = heads_of(model)
    assert head['type'] == 'region' and head['classes'] == 80 and len(head['anchors']) == 5
    x, (ours,) = run(model, 224, 224)
    assert ours.shape == (1, 425, 7, 7)

    with darknet_reference.LibDarknetProcess(cfg, weights, 224, 224) as ref:
        theirs = ref.predict(x, ours.size).reshape(5, 85, 7, 7)
    # darknet's region layer activates in place: logistic x, y, objectness; softmax classes
    mine = ours.reshape(5, 85, 7, 7).astype(np.float64)
    sig = lambda v: 1 / (1 + np.exp(-v))  # noqa: E731
    mine[:, [0, 1, 4]] = sig(mine[:, [0, 1, 4]])
    e = np.exp(mine[:, 5:] - mine[:, 5:].max(axis=1, keepdims=True))
    mine[:, 5:] = e / e.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(mine[:, 2:4], theirs[:, 2:4], rtol=1e-3, atol=1e-3 * np.abs(theirs[:, 2:4]).max())
    np.testing.assert_allclose(mine[:, [0, 1, 4]], theirs[:, [0, 1, 4]], atol=1e-4)
    np.testing.assert_allclose(mine[:, 5:], theirs[:, 5:], atol=1e-5)

    # any multiple of 32, rectangular too
    _, (rect,) = run(model, 320, 256)
    assert rect.shape == (1, 425, 8, 10)


SMALL_CFG = """
[net]
width=96
height=64
channels=3

[convolutional]
batch_normalize=1
filters=8
size=3
stride=2
pad=1
activation=leaky

[maxpool]
size=5
stride=1

[convolutional]
batch_normalize=1
filters=8
size=3
stride=1
pad=1
activation=relu

[shortcut]
from=-3
activation=linear

[maxpool]
size=2
stride=2

[convolutional]
batch_normalize=1
filters=16
size=1
stride=1
pad=1
activation=leaky

[upsample]
stride=2

[route]
layers=-1,3

[convolutional]
filters=18
size=1
stride=1
pad=1
activation=linear

[yolo]
mask=0,1,2
anchors=10,14, 23,27, 37,58
classes=1
num=3
"""


def test_shortcut_upsample_route_and_spp_pool_match_libdarknet(tmp_path):
    """A size-5 stride-1 pool (as in YOLOv3-SPP), relu, [shortcut], [upsample] and a
    two-layer [route] computed as darknet computes them, on a rectangular input."""
    cfg = tmp_path / 'small.cfg'
    cfg.write_text(SMALL_CFG)
    weights = str(tmp_path / 'small.weights')
    darknet.write_random_weights(str(cfg), weights, seed=4)
    model = darknet.convert(str(cfg), weights)
    head, = heads_of(model)
    assert head['stride'] == 2 and head['anchors'] == [[10, 14], [23, 27], [37, 58]]
    x, (ours,) = run(model, 96, 64, seed=5)
    assert ours.shape == (1, 18, 32, 48)
    with darknet_reference.LibDarknetProcess(str(cfg), weights) as ref:
        theirs = ref.predict(x, ours.size).reshape(3, 6, 32, 48)
    # darknet's yolo layer applies the logistic to x, y, objectness and classes in place
    mine = ours.reshape(3, 6, 32, 48).astype(np.float64)
    mine[:, [0, 1, 4, 5]] = 1 / (1 + np.exp(-mine[:, [0, 1, 4, 5]]))
    np.testing.assert_allclose(mine, theirs, rtol=1e-4, atol=1e-5)


def test_yolov4_tiny_route_groups_and_scale_x_y(tmp_path):
    cfg = tmp_path / 'yolov4-tiny.cfg'
    cfg.write_text(YOLOV4_TINY_CFG)
    # the official yolov4-tiny.weights holds 6,062,814 values after its 20-byte header
    assert darknet.expected_weight_count(str(cfg)) == 6062814
    weights = str(tmp_path / 'yolov4-tiny.weights')
    darknet.write_random_weights(str(cfg), weights, seed=2)
    model = darknet.convert(str(cfg), weights)
    heads = heads_of(model)
    assert [h['scale_x_y'] for h in heads] == [1.05, 1.05]
    assert [h['stride'] for h in heads] == [32, 16]
    assert heads[1]['anchors'] == [[23, 27], [37, 58], [81, 82]]
    assert any(n.op_type == 'Slice' for n in model.graph.node)
    _, (coarse, fine) = run(model, 416, 320)
    assert coarse.shape == (1, 255, 10, 13) and fine.shape == (1, 255, 20, 26)
    assert np.isfinite(coarse).all() and np.isfinite(fine).all()


def test_yolov4_tiny_real_weights_give_what_opencvs_darknet_reader_gives():
    """The official YOLOv4-tiny weights (make setup, fetch_models --model yolov4-tiny) on a real
    photo: each head's raw output, and the boxes and scores decoded from it (scale_x_y), are
    those of OpenCV's own darknet importer (cv2.dnn, an implementation apart from ours)."""
    import cv2
    from yolo_store.detection.detector import decode_darknet_head
    d = models_dir()
    cfg, weights = os.path.join(d, 'yolov4-tiny.cfg'), os.path.join(d, 'yolov4-tiny.weights')
    assert darknet.sha256_of(weights).startswith('cf9fbfd0')
    model = onnx.load(os.path.join(d, 'yolov4-tiny.onnx'))
    heads = heads_of(model)
    image = cv2.imread(os.path.join(DEBIAN_DATA, 'dog.jpg'))
    assert image is not None
    rgb = cv2.resize(image[:, :, ::-1], (416, 320), interpolation=cv2.INTER_AREA)
    x = (rgb.astype(np.float32) / 255).transpose(2, 0, 1)[None].copy()
    net = cv2.dnn.readNetFromDarknet(cfg, weights)
    net.setInput(x)
    yolo_layers = list(net.getUnconnectedOutLayersNames())
    names = list(net.getLayerNames())
    feeds = [names[names.index(n) - 1] for n in yolo_layers]     # the permuted raw head before each
    theirs = net.forward(feeds + yolo_layers)
    ours = session(model).run(None, {darknet.INPUT_NAME: x})
    found = 0
    for raw, their_raw, their_boxes, head in zip(ours, theirs[:2], theirs[2:], heads):
        np.testing.assert_allclose(raw.transpose(0, 2, 3, 1), their_raw, atol=1e-3)
        boxes, scores = decode_darknet_head(raw, head, 416, 320, -1.0)
        a, (_, _, gh, gw) = len(head['anchors']), raw.shape
        ai, gy, gx = np.nonzero(np.ones((a, gh, gw)))
        theirs_in_our_order = their_boxes[(gy * gw + gx) * a + ai]   # OpenCV: cell-major, anchors inside
        np.testing.assert_allclose(boxes / [416, 320, 416, 320], theirs_in_our_order[:, :4], atol=1e-4)
        kept = theirs_in_our_order[:, 5:] > 0                          # OpenCV zeroes scores below its threshold
        np.testing.assert_allclose(scores[kept], theirs_in_our_order[:, 5:][kept], atol=1e-4)
        found += int((scores > 0.35).sum())
    assert found >= 3           # the dog, the bicycle and the car at least: a real photo, real scores


def test_route_group_takes_the_second_half_and_batch_norm_folds(tmp_path):
    """conv(1x1, batch norm, 12 filters) -> route groups=2 group_id=1 -> a 1-anchor head:
    the head is channels 6..11 of darknet's batch-normalised convolution."""
    cfg = tmp_path / 'tiny.cfg'
    cfg.write_text('[net]\nchannels=3\n\n[convolutional]\nbatch_normalize=1\nfilters=12\nsize=1\n'
                   'stride=1\npad=1\nactivation=linear\n\n[route]\nlayers=-1\ngroups=2\ngroup_id=1\n\n'
                   '[yolo]\nmask=0\nanchors=10,10\nclasses=1\nnum=1\n')
    weights = str(tmp_path / 'tiny.weights')
    darknet.write_random_weights(str(cfg), weights, seed=3)
    values = np.fromfile(weights, '<f4', offset=20)
    bias, scale, mean, var = values[:12], values[12:24], values[24:36], values[36:48]
    w = values[48:].reshape(12, 3)
    model = darknet.convert(str(cfg), weights)
    x, (out,) = run(model, 64, 32)
    conv = np.einsum('oc,chw->ohw', w, x[0])
    expected = scale[:, None, None] * (conv - mean[:, None, None]) / (np.sqrt(var) + 1e-6)[:, None, None] \
        + bias[:, None, None]
    assert out.shape == (1, 6, 32, 64)
    np.testing.assert_allclose(out[0], expected[6:], rtol=1e-4, atol=1e-5)


def test_mismatched_cfg_and_weights_are_refused(tmp_path):
    v3 = os.path.join(DEBIAN_CFG, 'yolov3-tiny.cfg')
    v2 = os.path.join(DEBIAN_CFG, 'yolov2-tiny.cfg')
    v2_weights = str(tmp_path / 'v2.weights')
    darknet.write_random_weights(v2, v2_weights)
    with pytest.raises(darknet.DarknetError, match='does not match'):
        darknet.convert(v3, v2_weights)       # v3's layers need other sizes
    longer = str(tmp_path / 'longer.weights')
    darknet.write_random_weights(v2, longer, extra_values=7)
    with pytest.raises(darknet.DarknetError, match='does not match.*uses %d weight values but the file holds %d'
                       % (darknet.expected_weight_count(v2), darknet.expected_weight_count(v2) + 7)):
        darknet.convert(v2, longer)
    truncated = str(tmp_path / 'truncated.weights')
    with open(v2_weights, 'rb') as f, open(truncated, 'wb') as g:
        g.write(f.read(os.path.getsize(v2_weights) - 4000))
    with pytest.raises(darknet.DarknetError, match='holds only'):
        darknet.convert(v2, truncated)
    with pytest.raises(darknet.DarknetError, match='does not exist'):
        darknet.convert(v2, str(tmp_path / 'missing.weights'))


def test_bad_cfgs_name_the_problem(tmp_path):
    weights = str(tmp_path / 'w.weights')
    cfg = tmp_path / 'bad.cfg'
    cfg.write_text('[net]\nchannels=3\n\n[convolutional]\nfilters=18\nsize=1\nactivation=leaky\n\n[reorg]\nstride=2\n')
    darknet.write_random_weights(str(cfg), weights)
    with pytest.raises(darknet.DarknetError, match=r'bad.cfg:9 \[reorg\].*unsupported section'):
        darknet.convert(str(cfg), weights)
    cfg.write_text('[net]\nchannels=3\n\n[convolutional]\nfilters=17\nsize=1\nactivation=linear\n\n'
                   '[yolo]\nmask=0,1\nanchors=1,1,2,2\nclasses=4\n')
    darknet.write_random_weights(str(cfg), weights)
    with pytest.raises(darknet.DarknetError, match=r'17 channels, 2 anchors x \(5 \+ 4 classes\) = 18 expected'):
        darknet.convert(str(cfg), weights)
    cfg.write_text('[convolutional]\nfilters=1\n')
    with pytest.raises(darknet.DarknetError, match='first section must be \\[net\\]'):
        darknet.convert(str(cfg), weights)


def test_command_line_converter(tmp_path):
    d = models_dir()
    out = str(tmp_path / 'v3.onnx')
    assert darknet.main([os.path.join(d, 'yolov3-tiny.cfg'), os.path.join(d, 'yolov3-tiny.weights'), out,
                         '--names', os.path.join(d, 'coco.names')]) == 0
    assert heads_of(onnx.load(out))[0]['classes'] == 80
    wrong = str(tmp_path / 'v2.weights')
    darknet.write_random_weights(os.path.join(DEBIAN_CFG, 'yolov2-tiny.cfg'), wrong)
    assert darknet.main([os.path.join(d, 'yolov3-tiny.cfg'), wrong, str(tmp_path / 'x.onnx')]) == 1
    assert not os.path.exists(str(tmp_path / 'x.onnx'))


def test_the_reference_worker_that_cannot_load_the_network_says_so(tmp_path):
    """A cfg that is not there: the worker cannot load the network, and the caller gets
    that error instead of a worker started again and again and a call that never returns."""
    weights = tmp_path / 'yolov2-tiny.weights'
    darknet.write_random_weights(os.path.join(DEBIAN_CFG, 'yolov2-tiny.cfg'), str(weights), seed=1)
    with pytest.raises(darknet.DarknetError, match='cannot read cfg .*missing.cfg'):
        darknet_reference.LibDarknetProcess(str(tmp_path / 'missing.cfg'), str(weights), 224, 224)
