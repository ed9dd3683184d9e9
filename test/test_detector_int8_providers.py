"""The INT8 model make setup makes (yolo_store.detection.quantize): made, deterministic,
boxes agreeing with the float model on real photos; the execution provider choice
(``providers``) and the box agreement measure."""
import os

import numpy as np
import onnx
import pytest

from yolo_store.detection import darknet, quantize
from yolo_store.detection.detector import CPU_PROVIDER, Detection, Detector, DetectorError, resolve_providers
from yolo_store.detection.models import models_dir
from yolo_store.evaluation.box_agreement import box_agreement, iou_matrix
from yolo_store.node_params import YoloParams
from yolo_store.params import load

from test_detector import DARKNET_DATA, OPENCV_DATA, photo

INT8 = 'yolov3-tiny-int8.onnx'
ORT_KNOWN = ['CUDAExecutionProvider', 'TensorrtExecutionProvider', 'OpenVINOExecutionProvider', CPU_PROVIDER]


def int8_path():
    path = os.path.join(models_dir(), INT8)
    assert os.path.isfile(path), 'run make setup: no %s in %s' % (INT8, models_dir())
    return path


@pytest.mark.slow
def test_int8_model_is_made_and_its_boxes_agree_with_the_float_model():
    path = int8_path()
    model = onnx.load(path)
    ops = {n.op_type for n in model.graph.node}
    assert 'QLinearConv' in ops and 'Conv' not in ops, ops
    meta = {p.key: p.value for p in model.metadata_props}
    assert meta[quantize.QUANTIZED_FROM_KEY] == darknet.sha256_of(os.path.join(models_dir(), 'yolov3-tiny.onnx'))
    assert darknet.HEADS_KEY in meta and darknet.NAMES_KEY in meta
    assert os.path.getsize(path) < os.path.getsize(os.path.join(models_dir(), 'yolov3-tiny.onnx')) / 3

    # photographs the calibration never saw (opencv-doc's stereo pairs of a desk, its aloe
    # plant) and one it did, with five objects of three classes
    fp32, int8 = Detector(threads=2), Detector(INT8, threads=2)
    names = [os.path.join(OPENCV_DATA, n) for n in ('aloeR.jpg', 'left06.jpg', 'left13.jpg', 'right09.jpg')]
    images = [photo(p) for p in names + [os.path.join(DARKNET_DATA, 'person.jpg')]]
    ref, got = [fp32.detect(im) for im in images], [int8.detect(im) for im in images]
    assert [{d.label for d in g} for g in got] == [{'vase'}, {'laptop'}, {'laptop'}, {'keyboard'},
                                                   {'dog', 'horse', 'person'}]
    # Every box clearly above the threshold (0.35) has its twin in the other model's boxes;
    # one just at it may fall on either side.
    for a, b in ((ref, got), (got, ref)):
        clear = [[d for d in boxes if d.score >= 0.45] for boxes in a]
        matched, total = box_agreement(clear, b)
        assert total >= 8 and matched == total, (matched, total)
    assert box_agreement(ref, got)[0] >= 9
    for r, g in zip(ref, got):      # and the twins score alike
        for d in r:
            twins = [x for x in g if x.class_id == d.class_id and iou_matrix(
                np.array([[d.xmin, d.ymin, d.xmax, d.ymax]]), np.array([[x.xmin, x.ymin, x.xmax, x.ymax]]))[0, 0] >= 0.5]
            assert d.score < 0.45 or min(abs(x.score - d.score) for x in twins) < 0.15, (d, twins)


@pytest.mark.slow
def test_quantizing_again_gives_the_same_file(tmp_path):
    out = str(tmp_path / 'again.onnx')
    assert quantize.main([os.path.join(models_dir(), 'yolov3-tiny.onnx'), out]) == 0
    with open(out, 'rb') as a, open(int8_path(), 'rb') as b:
        assert a.read() == b.read()


def test_quantize_names_a_missing_calibration_image(monkeypatch):
    monkeypatch.setattr(quantize, 'CALIBRATION_FILES', ((DARKNET_DATA, 'no-such-photo.jpg'),))
    with pytest.raises(quantize.QuantizeError, match='no-such-photo.jpg is missing'):
        quantize.calibration_images()


def test_calibration_images_are_not_the_scored_recordings():
    folders = {os.path.realpath(folder) for folder, _ in quantize.CALIBRATION_FILES}
    assert folders == {os.path.realpath(DARKNET_DATA), os.path.realpath(quantize.OPENCV_DATA)}
    images = quantize.calibration_images()
    assert len(images) == len(quantize.CALIBRATION_FILES) == 14
    assert all(im.ndim == 3 and im.shape[2] == 3 and im.dtype == np.uint8 for im in images)


# --- execution providers -----------------------------------------------------------------------

def test_providers_keep_their_order_and_end_with_the_cpu():
    available = ['CUDAExecutionProvider', CPU_PROVIDER]
    assert resolve_providers([], available, ORT_KNOWN) == ([CPU_PROVIDER], [])
    assert resolve_providers([CPU_PROVIDER], available, ORT_KNOWN) == ([CPU_PROVIDER], [])
    assert resolve_providers(['CUDAExecutionProvider'], available, ORT_KNOWN) == (available, [])
    assert resolve_providers(['CUDAExecutionProvider', CPU_PROVIDER, 'CUDAExecutionProvider'], available,
                             ORT_KNOWN) == (available, [])


def test_a_provider_this_onnxruntime_lacks_is_left_out_with_a_warning():
    chosen, warnings = resolve_providers(['TensorrtExecutionProvider', 'CUDAExecutionProvider'],
                                         ['CUDAExecutionProvider', CPU_PROVIDER], ORT_KNOWN)
    assert chosen == ['CUDAExecutionProvider', CPU_PROVIDER]
    assert len(warnings) == 1 and 'TensorrtExecutionProvider is not in this onnxruntime' in warnings[0]


def test_an_unknown_provider_name_is_an_error_naming_it():
    with pytest.raises(DetectorError, match="unknown onnxruntime execution provider 'CUDAProvider'"):
        resolve_providers(['CUDAProvider', CPU_PROVIDER], [CPU_PROVIDER], ORT_KNOWN)
    with pytest.raises(DetectorError, match='must be a list'):
        resolve_providers('CUDAExecutionProvider', [CPU_PROVIDER], ORT_KNOWN)


def test_detector_falls_back_to_the_cpu_and_says_so():
    """This machine's onnxruntime has no CUDA: asked for it first, the detector runs on the CPU."""
    import onnxruntime as ort
    assert 'CUDAExecutionProvider' not in ort.get_available_providers()
    d = Detector(providers=['CUDAExecutionProvider', CPU_PROVIDER])
    assert d.providers_used == [CPU_PROVIDER]
    assert any('CUDAExecutionProvider is not in this onnxruntime' in w for w in d.provider_warnings)
    assert d.detect(photo(os.path.join(DARKNET_DATA, 'dog.jpg')))
    with pytest.raises(DetectorError, match="'CUDAExecutionPrvider'"):
        Detector(providers=['CUDAExecutionPrvider'])


def test_providers_parameter():
    assert YoloParams().providers == [CPU_PROVIDER]
    assert load(YoloParams, {'providers': ['CUDAExecutionProvider', CPU_PROVIDER]}, 'yolo').providers == [
        'CUDAExecutionProvider', CPU_PROVIDER]
    with pytest.raises(Exception, match='providers must be a list of onnxruntime execution provider names'):
        load(YoloParams, {'providers': [1]}, 'yolo')


# --- box agreement -----------------------------------------------------------------------------

def test_box_agreement_needs_the_same_class_and_iou_half():
    a = Detection('cup', 0.9, 0, 0, 10, 10, 41)
    shifted = Detection('cup', 0.9, 3, 0, 13, 10, 41)       # IoU 7/13
    far = Detection('cup', 0.9, 6, 0, 16, 10, 41)           # IoU 4/16
    other_class = Detection('bowl', 0.9, 0, 0, 10, 10, 45)
    assert box_agreement([[a]], [[shifted]]) == (1, 1)
    assert box_agreement([[a]], [[far, other_class]]) == (0, 1)
    assert box_agreement([[a, other_class], []], [[shifted], [a]]) == (1, 2)
    with pytest.raises(ValueError):
        box_agreement([[a]], [])


# --- the node ----------------------------------------------------------------------------------

def test_node_with_the_int8_model_and_cuda_asked_for_runs_on_the_cpu_and_says_so(start_node, rospy_node):
    import rospy
    from test_yolo_node import DOG, detect_service, photo_msg
    node = start_node('yolo_node', name='test_yolo_int8', params={
        'model': INT8, 'providers': ['CUDAExecutionProvider', CPU_PROVIDER]})
    detect = detect_service('/test_yolo_int8')
    labels = {b.Class for b in detect(photo_msg(DOG, rospy.Time(1, 0))).boxes.bounding_boxes}
    assert {'dog', 'car'} <= labels
    log = node.log()
    assert 'execution provider CUDAExecutionProvider is not in this onnxruntime' in log
    assert 'yolo: onnxruntime runs on CPUExecutionProvider' in log
    assert INT8 in log


def test_node_stops_on_an_unknown_provider_naming_it(start_node, rospy_node):
    from helpers import wait_for
    node = start_node('yolo_node', name='test_yolo_providers', params={'providers': ['CUDAExecutionPrvider']})
    wait_for(lambda: not node.running(), 30, what='the node to exit')
    assert "unknown onnxruntime execution provider 'CUDAExecutionPrvider'" in node.log()
