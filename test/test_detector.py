"""Detector: agreement with Debian's darknet (libdarknet.so) on real photos, the right
objects on real photos, ultralytics output layouts, NMS, letterbox, class lists."""
import os

import cv2
import numpy as np
import onnx
import pytest
import skimage.data
from onnx import TensorProto, helper, numpy_helper

from yolo_store.detection import darknet
from yolo_store.detection.labels import canonical_label
from yolo_store.detection.models import models_dir as installed_models

import darknet_reference
from yolo_store.detection.detector import (Detection, Detector, DetectorError, decode_darknet_head,
                                 letterbox_geometry, nms, output_layout)
from yolo_store.conversions.tum import read_frames, load_rgb

from helpers import shared_data

DARKNET_DATA = '/usr/share/darknet/data'
OPENCV_DATA = '/usr/share/doc/opencv-doc/examples/data'


def models_dir():
    path = installed_models()
    assert os.path.isfile(os.path.join(path, 'yolov3-tiny.onnx')), 'run make setup: no yolov3-tiny.onnx in %s' % path
    return path


def photo(path):
    bgr = cv2.imread(path)
    assert bgr is not None, 'cannot read %s' % path
    return np.ascontiguousarray(bgr[:, :, ::-1])


@pytest.fixture(scope='module')
def reference():
    d = models_dir()
    with darknet_reference.LibDarknetProcess(os.path.join(d, 'yolov3-tiny.cfg'), os.path.join(d, 'yolov3-tiny.weights')) as ref:
        yield ref


def iou(a, b):
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


@pytest.mark.parametrize('size', [(416, 320), (416, 416)])
def test_matches_libdarknet_on_real_photos(reference, size):
    """Same cfg, weights and input size as darknet's own pipeline (letterbox_image,
    network_predict, get_network_boxes, do_nms_sort): same classes, corners within 3 px,
    scores within 0.02."""
    threshold = 0.35
    detector = Detector(input_size=size, conf_threshold=threshold, cross_class_nms_iou=1.0, threads=2)
    reference.resize(*size)
    compared = 0
    for name in ('dog.jpg', 'person.jpg', 'horses.jpg'):
        rgb = photo(os.path.join(DARKNET_DATA, name))
        theirs = reference.detect(rgb, thresh=threshold, nms=0.45)
        ours = detector.detect(rgb)
        assert theirs, 'darknet found nothing in %s' % name
        unmatched = list(ours)
        for k, score, *box in theirs:
            candidates = [d for d in unmatched if d.class_id == k]
            best = max(candidates, key=lambda d: iou(box, d[2:6]), default=None)
            if best is None:
                # only a detection right at the threshold may fall on the other side of it
                assert score < threshold + 0.02, '%s: darknet %s %.3f %s missing in ours %s' % (
                    name, detector.names[k], score, box, ours)
                continue
            unmatched.remove(best)
            assert abs(best.score - score) < 0.02, (name, best, score)
            assert np.abs(np.array(best[2:6]) - box).max() < 3.0, (name, best, box)
            compared += 1
        assert all(d.score < threshold + 0.02 for d in unmatched), '%s: extra %s' % (name, unmatched)
    assert compared >= 10


def labels(detections):
    return {d.label for d in detections}


def centre(d):
    return (d.xmin + d.xmax) / 2, (d.ymin + d.ymax) / 2


def test_real_photos_give_the_right_objects():
    # darknet's size for darknet's sample (768x576): dog, bicycle, cars, as in the darknet README
    dog = Detector(input_size=(416, 416)).detect(photo(os.path.join(DARKNET_DATA, 'dog.jpg')))
    assert {'dog', 'bicycle', 'car'} <= labels(dog)
    by_label = {}
    for d in dog:
        by_label.setdefault(d.label, d)
    x, y = centre(by_label['dog'])
    assert x < 300 and y > 300           # the dog sits bottom left
    x, y = centre(by_label['bicycle'])
    assert 300 < x < 480 and 200 < y < 400
    x, y = centre(by_label['car'])
    assert x > 480 and y < 200           # the car is parked top right

    detector = Detector()                # defaults: 416x320, threshold 0.35
    cups = [d for d in detector.detect(skimage.data.coffee()) if d.label == 'cup']
    assert len(cups) == 1
    x, y = centre(cups[0])
    assert 200 < x < 400 and 100 < y < 250
    fruits = photo(os.path.join(OPENCV_DATA, 'fruits.jpg'))
    oranges = [d for d in detector.detect(fruits) if d.label == 'orange']
    assert len(oranges) >= 1
    assert any(centre(d)[0] > 300 and centre(d)[1] > 250 for d in oranges)  # bottom right orange
    for d in oranges:
        assert 0 <= d.xmin < d.xmax <= fruits.shape[1] - 1 and 0 <= d.ymin < d.ymax <= fruits.shape[0] - 1


def test_recorded_desk_frames():
    frames = read_frames(shared_data('tum_fr1_desk'))
    detector = Detector()
    found = set()
    for frame in frames[::100]:
        rgb = load_rgb(frame.rgb_path)
        assert rgb.shape == (480, 640, 3)
        found |= labels(detector.detect(rgb))
    # an office desk: monitors, keyboards, a laptop
    assert {'tvmonitor', 'keyboard'} <= found


def test_one_label_per_box_on_a_recorded_frame():
    """Frame 190 of fr1/desk: YOLOv3-tiny's independent class scores give the monitor's
    box as both tvmonitor and laptop; the class-agnostic pass keeps the better one."""
    rgb = load_rgb(read_frames(shared_data('tum_fr1_desk'))[190].rgb_path)
    every_label = Detector(cross_class_nms_iou=1.0).detect(rgb)
    twins = [(a, b) for i, a in enumerate(every_label) for b in every_label[i + 1:]
             if a.label != b.label and iou(a[2:6], b[2:6]) > 0.95]
    assert twins and {twins[0][0].label, twins[0][1].label} == {'tvmonitor', 'laptop'}
    best, worse = twins[0]                      # best score first
    ours = Detector().detect(rgb)
    assert best in ours and worse not in ours
    assert [d for d in every_label if d is not worse and all(d is not w for _, w in twins)] == ours
    assert all(iou(a[2:6], b[2:6]) <= 0.7 for i, a in enumerate(ours) for b in ours[i + 1:])
    with pytest.raises(DetectorError, match='cross_class_nms_iou'):
        Detector(cross_class_nms_iou=0)


# --- ultralytics layouts ----------------------------------------------------------------------

COCO_SPELLING = {'motorbike': 'motorcycle', 'aeroplane': 'airplane', 'sofa': 'couch',
                 'pottedplant': 'potted plant', 'diningtable': 'dining table', 'tvmonitor': 'tv'}


def ultralytics_model(layout, width=416, height=320):
    """The YOLOv3-tiny model with its heads decoded in the graph into the ultralytics
    export layout ('v8': [1, 4+C, N], 'v5': [1, N, 5+C]), fixed input size, COCO class
    names in ultralytics' metadata form."""
    base = onnx.load(os.path.join(models_dir(), 'yolov3-tiny.onnx'))
    meta = {p.key: p.value for p in base.metadata_props}
    import json
    heads = json.loads(meta[darknet.HEADS_KEY])
    names = [COCO_SPELLING.get(n, n) for n in json.loads(meta['names'])]
    g = base.graph
    nodes, inits, outs = [], [], []

    def const(name, value):
        inits.append(numpy_helper.from_array(np.asarray(value), name))
        return name

    def node(op, inputs, name, **kw):
        nodes.append(helper.make_node(op, inputs, [name], **kw))
        return name

    for i, h in enumerate(heads):
        s, a, c = h['stride'], len(h['anchors']), h['classes']
        gw, gh = width // s, height // s
        p = 'u%d_' % i
        r = node('Reshape', [h['output'], const(p + 'shape', np.array([a, 5 + c, gh * gw], np.int64))], p + 'r')

        def part(lo, hi, tag):
            return node('Slice', [r, const(p + tag + 's', np.array([lo], np.int64)),
                                  const(p + tag + 'e', np.array([hi], np.int64)),
                                  const(p + tag + 'a', np.array([1], np.int64))], p + tag)
        gy, gx = np.mgrid[0:gh, 0:gw]
        grid = np.stack([gx.ravel(), gy.ravel()])[None].astype(np.float32)
        xy = node('Mul', [node('Add', [node('Sigmoid', [part(0, 2, 'xy')], p + 'sxy'), const(p + 'grid', grid)],
                               p + 'gxy'), const(p + 'stride', np.float32(s))], p + 'cxy')
        anchors = np.asarray(h['anchors'], np.float32)[:, :, None]
        wh = node('Mul', [node('Exp', [part(2, 4, 'wh')], p + 'ewh'), const(p + 'anchors', anchors)], p + 'pwh')
        obj = node('Sigmoid', [part(4, 5, 'obj')], p + 'sobj')
        cls = node('Sigmoid', [part(5, 5 + c, 'cls')], p + 'scls')
        if layout == 'v8':
            score = node('Mul', [obj, cls], p + 'score')
            cat = node('Concat', [xy, wh, score], p + 'cat', axis=1)                  # A, 4+C, G
            t = node('Transpose', [cat], p + 't', perm=[1, 0, 2])                     # 4+C, A, G
            outs.append(node('Reshape', [t, const(p + 'oshape', np.array([1, 4 + c, a * gh * gw], np.int64))],
                             p + 'out'))
        else:
            cat = node('Concat', [xy, wh, obj, cls], p + 'cat', axis=1)               # A, 5+C, G
            t = node('Transpose', [cat], p + 't', perm=[0, 2, 1])                     # A, G, 5+C
            outs.append(node('Reshape', [t, const(p + 'oshape', np.array([1, a * gh * gw, 5 + c], np.int64))],
                             p + 'out'))
    node('Concat', outs, 'output0', axis=2 if layout == 'v8' else 1)
    c = heads[0]['classes']
    n = sum(len(h['anchors']) * (width // h['stride']) * (height // h['stride']) for h in heads)
    shape = [1, 4 + c, n] if layout == 'v8' else [1, n, 5 + c]
    graph = helper.make_graph(list(g.node) + nodes, 'ultralytics_' + layout,
                              [helper.make_tensor_value_info('images', TensorProto.FLOAT, [1, 3, height, width])],
                              [helper.make_tensor_value_info('output0', TensorProto.FLOAT, shape)],
                              list(g.initializer) + inits)
    model = helper.make_model(graph, opset_imports=list(base.opset_import))
    model.ir_version = base.ir_version
    entry = model.metadata_props.add()
    entry.key, entry.value = 'names', repr({i: n for i, n in enumerate(names)})
    return model


@pytest.mark.parametrize('layout', ['v8', 'v5'])
def test_ultralytics_layouts_give_the_darknet_results(tmp_path, layout):
    path = str(tmp_path / ('yolo_%s.onnx' % layout))
    onnx.save(ultralytics_model(layout), path)
    # the input size parameter is overridden by the model's fixed 416x320
    ultra = Detector(path, input_size=(640, 640), conf_threshold=0.3)
    assert ultra.kind == 'ultralytics' and (ultra.in_width, ultra.in_height) == (416, 320)
    assert ultra.names[3] == 'motorbike' and ultra.names[62] == 'tvmonitor'   # COCO names as darknet's
    reference = Detector(conf_threshold=0.3)
    for rgb in (photo(os.path.join(DARKNET_DATA, 'person.jpg')), skimage.data.coffee()):
        ours, theirs = ultra.detect(rgb), reference.detect(rgb)
        assert ours and [d.label for d in ours] == [d.label for d in theirs]
        np.testing.assert_allclose([d[1:6] for d in ours], [d[1:6] for d in theirs], atol=1e-3)


def test_output_layout_from_shape():
    assert output_layout((1, 84, 8400), 80) == 'v8'
    assert output_layout((1, 25200, 85), 80) == 'v5'
    assert output_layout((1, 6, 2100)) == 'v8'
    assert output_layout((1, 2100, 7)) == 'v5'
    with pytest.raises(DetectorError, match='fits neither'):
        output_layout((1, 90, 8400), 80)
    with pytest.raises(DetectorError, match='neither'):
        output_layout((1, 255, 13, 13), 80)


# --- pure pieces ------------------------------------------------------------------------------

def logit(p):
    return np.log(p / (1 - p))


def test_decode_yolo_head_cell():
    """One confident cell of a 2-anchor, 3-class [yolo] head on a 4x2 grid (stride 32)."""
    head = {'type': 'yolo', 'anchors': [[10, 20], [40, 30]], 'classes': 3, 'scale_x_y': 1.0}
    raw = np.full((1, 2 * 8, 2, 4), -20.0, np.float32)
    cell = raw[0].reshape(2, 8, 2, 4)
    cell[1, :, 1, 2] = [logit(0.25), logit(0.5), np.log(2.0), 0.0, logit(0.8), -20, logit(0.9), logit(0.3)]
    raw = cell.reshape(1, 16, 2, 4)
    boxes, scores = decode_darknet_head(raw, head, 128, 64, 0.2)
    assert boxes.shape == (1, 4) and scores.shape == (1, 3)
    np.testing.assert_allclose(boxes[0], [(2 + 0.25) * 32, (1 + 0.5) * 32, 2 * 40, 30], rtol=1e-5)
    np.testing.assert_allclose(scores[0], [0, 0.8 * 0.9, 0.8 * 0.3], rtol=1e-5)   # 0.24 > 0.2 kept
    # scale_x_y stretches the sigmoid around the cell centre (YOLOv4)
    boxes, _ = decode_darknet_head(raw, dict(head, scale_x_y=1.2), 128, 64, 0.2)
    assert boxes[0, 0] == pytest.approx((2 + 0.25 * 1.2 - 0.1) * 32, rel=1e-5)
    # objectness below the threshold: no candidate at all
    assert decode_darknet_head(raw, head, 128, 64, 0.85)[0].shape == (0, 4)


def test_decode_region_head_cell():
    """[region] (YOLOv2): anchors in grid cells, softmax over the classes."""
    head = {'type': 'region', 'anchors': [[1.5, 2.0]], 'classes': 2}
    raw = np.full((1, 7, 3, 3), -20.0, np.float32)
    raw[0, :, 0, 1] = [0.0, 0.0, 0.0, np.log(0.5), logit(0.9), np.log(3.0), 0.0]
    boxes, scores = decode_darknet_head(raw, head, 96, 96, 0.1)
    np.testing.assert_allclose(boxes[0], [(1 + 0.5) * 32, (0 + 0.5) * 32, 1.5 * 32, 1.0 * 32], rtol=1e-5)
    np.testing.assert_allclose(scores[0], [0.9 * 0.75, 0.9 * 0.25], rtol=1e-5)
    with pytest.raises(DetectorError, match='expected 1 anchors x'):
        decode_darknet_head(raw[:, :6], head, 96, 96, 0.1)


def test_letterbox_geometry_as_darknet():
    assert letterbox_geometry(640, 480, 416, 320) == (416, 312, 0, 4)
    assert letterbox_geometry(640, 480, 416, 416) == (416, 312, 0, 52)
    assert letterbox_geometry(480, 640, 416, 320) == (240, 320, 88, 0)
    assert letterbox_geometry(600, 400, 320, 320) == (320, 213, 0, 53)


def test_letterbox_tensor():
    d = Detector(input_size=(320, 320))
    rgb = np.zeros((100, 200, 3), np.uint8)
    rgb[:, :, 0] = 255
    t = d.letterbox(rgb)
    assert t.shape == (1, 3, 320, 320) and t.dtype == np.float32
    new_w, new_h, dx, dy = letterbox_geometry(200, 100, 320, 320)
    assert (new_w, new_h, dx, dy) == (320, 160, 0, 80)
    assert np.all(t[0, :, :dy] == 0.5) and np.all(t[0, :, dy + new_h:] == 0.5)   # grey border
    np.testing.assert_allclose(t[0, 0, dy:dy + new_h], 1.0, atol=1e-6)            # red, scaled to [0, 1]
    np.testing.assert_allclose(t[0, 1:, dy:dy + new_h], 0.0, atol=1e-6)


def test_nms_is_class_wise_and_greedy():
    boxes = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [0, 0, 10, 10], [20, 20, 30, 30], [2, 0, 12, 10]], float)
    scores = np.array([0.9, 0.8, 0.7, 0.6, 0.95])
    classes = np.array([0, 0, 1, 0, 0])
    keep = nms(boxes, scores, classes, 0.45)
    # box 4 (0.95) suppresses 0 (IoU 0.67) and 1 (IoU 0.68); class 1 and the far box stay
    assert list(keep) == [4, 2, 3]
    assert list(nms(boxes, scores, classes, 0.675)) == [4, 0, 2, 3]   # only box 1 is over 0.675
    assert list(nms(boxes, scores, classes, 0.7)) == [4, 0, 1, 2, 3]
    assert nms(np.zeros((0, 4)), np.zeros(0), np.zeros(0, int), 0.45).size == 0


def test_labels_keep_darknet_spellings_with_coco_aliases():
    assert canonical_label('dining table') == 'diningtable'
    assert canonical_label('TV') == 'tvmonitor'
    assert canonical_label('potted  plant') == 'pottedplant'
    assert canonical_label('cup') == 'cup'
    d = Detector(classes=['tv', 'Couch'], exclude_classes=['sofa'])
    assert d.class_mask.sum() == 1 and d.class_mask[d.names.index('tvmonitor')]
    with pytest.raises(DetectorError, match="unknown class 'cupp' in classes"):
        Detector(classes=['cupp'])


def test_class_lists_filter_detections():
    rgb = photo(os.path.join(DARKNET_DATA, 'person.jpg'))
    everything = labels(Detector().detect(rgb))
    assert {'person', 'horse', 'dog'} <= everything
    assert labels(Detector(classes=['dog', 'horse']).detect(rgb)) == {'dog', 'horse'}
    assert labels(Detector(exclude_classes=['person']).detect(rgb)) == everything - {'person'}


def test_images_under_2_px_are_refused_naming_their_size():
    d = Detector()
    for h, w in ((1, 5), (5, 1), (1, 1), (0, 0)):
        with pytest.raises(DetectorError) as refused:
            d.detect(np.full((h, w, 3), 127, np.uint8))
        assert str(refused.value) == ('image is %dx%d px (width x height), too small: width and height must be '
                                      'at least 2 px' % (w, h))
    assert d.detect(np.full((2, 2, 3), 127, np.uint8)) == []
    # very thin images are letterboxed to at least one input row or column (not to nothing)
    assert d.detect(np.full((2, 2000, 3), 127, np.uint8)) == []
    assert d.detect(np.full((2000, 2, 3), 127, np.uint8)) == []


def test_bad_input_is_a_clear_error(tmp_path):
    d = Detector()
    with pytest.raises(DetectorError, match=r'expected an \(H, W, 3\) uint8 RGB image'):
        d.detect(np.zeros((480, 640), np.uint8))
    with pytest.raises(DetectorError, match='uint8'):
        d.detect(np.zeros((480, 640, 3), np.float32))
    assert d.detect(np.full((480, 640, 3), 127, np.uint8)) == []
    with pytest.raises(DetectorError, match='multiples of 32'):
        Detector(input_size=(400, 300))
    with pytest.raises(DetectorError, match='not found'):
        Detector('no_such_model.onnx')
    junk = tmp_path / 'junk.onnx'
    junk.write_bytes(b'not a model')
    with pytest.raises(DetectorError, match='cannot read model'):
        Detector(str(junk))
    short = tmp_path / 'short.names'
    short.write_text('person\ncar\n')
    with pytest.raises(DetectorError, match='2 class names for a model with 80 classes'):
        Detector(names=str(short))


def test_darknet_cfg_model_is_converted_in_memory():
    d = models_dir()
    from_cfg = Detector(os.path.join(d, 'yolov3-tiny.cfg'), weights=os.path.join(d, 'yolov3-tiny.weights'))
    rgb = skimage.data.coffee()
    assert from_cfg.detect(rgb) == Detector().detect(rgb)
    assert isinstance(from_cfg.detect(rgb)[0], Detection)
    with pytest.raises(DetectorError, match='needs a weights file'):
        Detector(os.path.join(d, 'yolov3-tiny.cfg'))


def test_detections_are_drawn_on_a_copy():
    from yolo_store.detection.detector import Detection, class_colour, draw_detections
    rgb = np.full((120, 160, 3), 200, np.uint8)
    d = Detection('cup', 0.87, 40.2, 30.0, 100.0, 90.0, 41)
    out = draw_detections(rgb, [d])
    assert (rgb == 200).all()                              # the input is untouched
    colour = class_colour(41)
    assert tuple(out[60, 40]) == colour and tuple(out[60, 100]) == colour   # left and right edges
    assert tuple(out[90, 70]) == colour                                     # bottom edge
    assert (out[45:85, 45:95] == 200).all()                                 # inside stays the image
    assert (out[0:10, :] == 200).all() and (out[100:, :] == 200).all()      # far from the box too
    assert (out[15:29, 41:90] != 200).any()                                 # the label above the box
    assert class_colour(41) != class_colour(62) and class_colour(41) == colour
    # A box at the top edge gets its label inside; boxes reaching past the image are clipped.
    top = draw_detections(rgb, [Detection('tvmonitor', 0.5, -10, -5, 200, 60, 62)])
    assert top.shape == rgb.shape and tuple(top[30, 0]) == class_colour(62)
