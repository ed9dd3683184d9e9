"""Debian's ``libdarknet.so`` through ctypes: the reference implementation the tests and
``make bench`` compare the ONNX conversion and the detector with (test-only: needs
Debian's darknet package)."""
import ctypes

import numpy as np

from yolo_store.detection.darknet import DarknetError, option_int, parse_cfg

LIBDARKNET = '/usr/lib/darknet/libdarknet.so'


class _Box(ctypes.Structure):
    _fields_ = [('x', ctypes.c_float), ('y', ctypes.c_float), ('w', ctypes.c_float), ('h', ctypes.c_float)]


class _Detection(ctypes.Structure):
    _fields_ = [('bbox', _Box), ('classes', ctypes.c_int), ('prob', ctypes.POINTER(ctypes.c_float)),
                ('mask', ctypes.POINTER(ctypes.c_float)), ('objectness', ctypes.c_float),
                ('sort_class', ctypes.c_int)]


class _Image(ctypes.Structure):
    _fields_ = [('w', ctypes.c_int), ('h', ctypes.c_int), ('c', ctypes.c_int),
                ('data', ctypes.POINTER(ctypes.c_float))]


class LibDarknet:
    """Debian's original darknet C library (``libdarknet.so``) through ctypes.

    ``detect(rgb)`` runs darknet's own pipeline (letterbox_image, network_predict,
    get_network_boxes, do_nms_sort) and returns (class_id, score, xmin, ymin, xmax,
    ymax) tuples in image pixels, clipped like darknet's ``draw_detections``.
    """

    def __init__(self, cfg_path, weights_path, width=None, height=None, library=LIBDARKNET):
        lib = ctypes.CDLL(library)
        lib.load_network.restype = ctypes.c_void_p
        lib.load_network.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_int]
        lib.resize_network.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_int]
        lib.network_predict_image.restype = ctypes.POINTER(ctypes.c_float)
        lib.network_predict_image.argtypes = [ctypes.c_void_p, _Image]
        lib.get_network_boxes.restype = ctypes.POINTER(_Detection)
        lib.get_network_boxes.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_int, ctypes.c_float,
                                          ctypes.c_float, ctypes.POINTER(ctypes.c_int), ctypes.c_int,
                                          ctypes.POINTER(ctypes.c_int)]
        lib.do_nms_sort.argtypes = [ctypes.POINTER(_Detection), ctypes.c_int, ctypes.c_int, ctypes.c_float]
        lib.free_detections.argtypes = [ctypes.POINTER(_Detection), ctypes.c_int]
        lib.network_predict.restype = ctypes.POINTER(ctypes.c_float)
        lib.network_predict.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_float)]
        lib.network_width.argtypes = lib.network_height.argtypes = [ctypes.c_void_p]
        self.lib = lib
        self.classes = None
        for kind, opts in parse_cfg(cfg_path):
            if kind in ('yolo', 'region'):
                self.classes = option_int(opts, 'classes', 20)
        self.net = lib.load_network(cfg_path.encode(), weights_path.encode(), 0)
        if not self.net:
            raise DarknetError('libdarknet could not load %s / %s' % (cfg_path, weights_path))
        self.width, self.height = lib.network_width(self.net), lib.network_height(self.net)
        if width and height:
            self.resize(width, height)

    def resize(self, width, height):
        """Run the network at another input size from now on."""
        self.lib.resize_network(self.net, int(width), int(height))
        self.width, self.height = self.lib.network_width(self.net), self.lib.network_height(self.net)

    def predict(self, tensor, count):
        """The first ``count`` values of the last layer's output for a 1x3xHxW input tensor.

        Darknet's [yolo] and [region] layers apply their activations in place, so for
        those this is the activated head output.
        """
        tensor = np.ascontiguousarray(tensor, dtype=np.float32)
        if tensor.shape != (1, 3, self.height, self.width):
            raise DarknetError('input %s does not match the network size 1x3x%dx%d'
                               % (tensor.shape, self.height, self.width))
        out = self.lib.network_predict(self.net, tensor.ctypes.data_as(ctypes.POINTER(ctypes.c_float)))
        return np.ctypeslib.as_array(out, shape=(count,)).copy()

    def detect(self, rgb, thresh=0.5, nms=0.45):
        rgb = np.asarray(rgb)
        h, w = rgb.shape[:2]
        # darknet images are planar float RGB in [0, 1]
        planar = np.ascontiguousarray(rgb.transpose(2, 0, 1), dtype=np.float32) / np.float32(255)
        image = _Image(w, h, 3, planar.ctypes.data_as(ctypes.POINTER(ctypes.c_float)))
        self.lib.network_predict_image(self.net, image)
        count = ctypes.c_int(0)
        dets = self.lib.get_network_boxes(self.net, w, h, thresh, 0.5, None, 1, ctypes.byref(count))
        n = count.value
        if nms:
            self.lib.do_nms_sort(dets, n, self.classes, nms)
        found = []
        for i in range(n):
            d = dets[i]
            b = d.bbox
            for k in range(self.classes):
                p = d.prob[k]
                if p > thresh:
                    found.append((k, float(p),
                                  max(0.0, (b.x - b.w / 2) * w), max(0.0, (b.y - b.h / 2) * h),
                                  min(w - 1.0, (b.x + b.w / 2) * w), min(h - 1.0, (b.y + b.h / 2) * h)))
        self.lib.free_detections(dets, n)
        return found


def _worker_main(conn, args):
    """A LibDarknet made of ``args``, answering (method, args) requests on ``conn`` with
    ('ok', result) or ('error', message); its construction answers first."""
    try:
        worker = LibDarknet(*args)
    except Exception as e:      # noqa: BLE001 -- sent to the caller, which raises it
        conn.send(('error', '%s: %s' % (type(e).__name__, e)))
        return
    conn.send(('ok', None))
    while True:
        try:
            request = conn.recv()
        except EOFError:
            return
        if request is None:
            return
        method, call_args = request
        try:
            conn.send(('ok', getattr(worker, method)(*call_args)))
        except Exception as e:  # noqa: BLE001
            conn.send(('error', '%s: %s' % (type(e).__name__, e)))


class LibDarknetProcess:
    """``LibDarknet`` in a separate process, with the same methods.

    Debian's libdarknet is built with -ffast-math: loading it switches the whole process
    to flush-to-zero floating point. A worker process keeps the caller's numerics intact.
    A worker that fails to load the network raises DarknetError here (a process pool would
    start it again for ever).
    """

    def __init__(self, cfg_path, weights_path, width=None, height=None, library=LIBDARKNET):
        import multiprocessing
        context = multiprocessing.get_context('spawn')
        self.conn, child = context.Pipe()
        self.process = context.Process(target=_worker_main, daemon=True,
                                       args=(child, (cfg_path, weights_path, width, height, library)))
        self.process.start()
        child.close()
        self._answer()

    def _answer(self):
        try:
            status, value = self.conn.recv()
        except EOFError:
            raise DarknetError('the darknet worker process ended (exit code %s)' % self.process.exitcode)
        if status != 'ok':
            raise DarknetError(value)
        return value

    def _call(self, method, *args):
        self.conn.send((method, args))
        return self._answer()

    def detect(self, rgb, thresh=0.5, nms=0.45):
        return self._call('detect', rgb, thresh, nms)

    def predict(self, tensor, count):
        return self._call('predict', tensor, count)

    def resize(self, width, height):
        return self._call('resize', width, height)

    def close(self):
        if self.process.is_alive():
            try:
                self.conn.send(None)
            except OSError:
                pass
            self.process.join(10)
            if self.process.is_alive():
                self.process.terminate()
                self.process.join()
        self.conn.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
