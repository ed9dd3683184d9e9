"""An INT8 copy of a darknet ONNX model (onnxruntime's static quantization; no rospy).

``make setup`` makes ``yolov3-tiny-int8.onnx`` beside ``yolov3-tiny.onnx`` with

    python3 -m yolo_store.detection.quantize yolov3-tiny.onnx yolov3-tiny-int8.onnx

QOperator format (QLinearConv), weights int8 per output channel, activations uint8 with
min/max ranges from calibration images letterboxed as the detector letterboxes them.
``reduce_range`` (7-bit weights): without it the uint8 x int8 products of AVX2 CPUs
without VNNI saturate and half the boxes change (doc/detector.md). The calibration
images are photographs Debian packages ship (never the recorded sequences the
map is scored on); the result is the same file on every run.
"""
import argparse
import logging
import os
import sys

import numpy as np

from yolo_store.conversions.tum import load_rgb
from yolo_store.detection.detector import Letterbox

DARKNET_DATA = '/usr/share/darknet/data'
OPENCV_DATA = '/usr/share/doc/opencv-doc/examples/data'
# (folder, file): photographs of the darknet and opencv-doc Debian packages
CALIBRATION_FILES = tuple((DARKNET_DATA, n) for n in (
    'dog.jpg', 'eagle.jpg', 'giraffe.jpg', 'horses.jpg', 'kite.jpg', 'person.jpg', 'scream.jpg')) + tuple(
    (OPENCV_DATA, n) for n in (
        'home.jpg', 'fruits.jpg', 'messi5.jpg', 'baboon.jpg', 'box_in_scene.png', 'board.jpg', 'building.jpg'))
CALIBRATION_SIZE = (416, 320)       # the detector's default input (width, height)
QUANTIZED_FROM_KEY = 'quantized_from_sha256'


class QuantizeError(RuntimeError):
    """A calibration image or model that cannot be used; the text says which."""


def calibration_images():
    """The calibration images as (H, W, 3) uint8 RGB, always in the same order."""
    images = []
    for folder, name in CALIBRATION_FILES:
        path = os.path.join(folder, name)
        if not os.path.isfile(path):
            raise QuantizeError('calibration image %s is missing (Debian packages darknet and opencv-doc, '
                                'tools/apt-packages.txt)' % path)
        images.append(load_rgb(path))
    return images


def quantize(fp32_path, out_path, images=None, input_size=CALIBRATION_SIZE):
    """Write the INT8 model of the darknet ONNX model ``fp32_path`` to ``out_path``."""
    import onnx
    from onnxruntime.quantization import (CalibrationDataReader, CalibrationMethod, QuantFormat, QuantType,
                                          quantize_static)
    from yolo_store.detection import darknet

    proto = onnx.load(fp32_path)
    input_name = proto.graph.input[0].name
    letterbox = Letterbox(*input_size)
    tensors = [letterbox(im) for im in (calibration_images() if images is None else images)]

    class Reader(CalibrationDataReader):
        def __init__(self):
            self._items = iter(tensors)

        def get_next(self):
            t = next(self._items, None)
            return None if t is None else {input_name: t}

    tmp = out_path + '.tmp'
    root = logging.getLogger()
    level = root.level
    # quantize_static advises its shape pre-processing on the root logger; the graph has no
    # shapes it could add (the input is dynamic), so the advice is noise here.
    root.setLevel(logging.ERROR)
    try:
        quantize_static(fp32_path, tmp, Reader(), quant_format=QuantFormat.QOperator, per_channel=True,
                        reduce_range=True, weight_type=QuantType.QInt8, activation_type=QuantType.QUInt8,
                        calibrate_method=CalibrationMethod.MinMax)
    finally:
        root.setLevel(level)
    model = onnx.load(tmp)
    meta = {p.key: p.value for p in model.metadata_props}
    missing = [p for p in proto.metadata_props if p.key not in meta]
    for p in missing:       # the head parameters and names the detector decodes with
        entry = model.metadata_props.add()
        entry.key, entry.value = p.key, p.value
    entry = model.metadata_props.add()
    entry.key, entry.value = QUANTIZED_FROM_KEY, darknet.sha256_of(fp32_path)
    os.remove(tmp)
    darknet.save(model, out_path)


def main(argv=None):
    parser = argparse.ArgumentParser(description='INT8 copy of a darknet ONNX model (static quantization).')
    parser.add_argument('onnx', help='the float model (from python3 -m yolo_store.detection.darknet)')
    parser.add_argument('out', help='the INT8 model to write')
    args = parser.parse_args(argv)
    try:
        quantize(args.onnx, args.out)
    except (QuantizeError, OSError) as e:
        sys.stderr.write('error: %s\n' % e)
        return 1
    print('wrote %s' % args.out)
    return 0


if __name__ == '__main__':
    sys.exit(main())
