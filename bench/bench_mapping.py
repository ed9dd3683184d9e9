"""Object mapping time per 640x480 cloud of TUM fr1/desk, everything except the detector:
PointCloud2 parsing, RGB extraction (and the Detect request image), nearest-valid
search, cross / cluster, transform to map and the pom_Array message.

Prints ``mapping_ms_median_<estimator>`` (goal <= 5 ms; the thesis measured 330 ms per
image on its laptop), the 90th percentile and the minimum (closest to an idle
machine), and the number of boxes per cloud it was measured with.
"""
import os
import sys
import time

import genpy
import numpy as np
from std_msgs.msg import Header

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'test'))
from helpers import shared_data  # noqa: E402
from yolo_store.mapping import lifting
from yolo_store.conversions import tum  # noqa: E402
from yolo_store.conversions.cloud import arrays_to_cloud, cloud_to_arrays, depth_to_xyz  # noqa: E402
from yolo_store.detection.detector import Detector  # noqa: E402
from yolo_store.conversions.image import rgb_to_image  # noqa: E402
from yolo_store.nodes.object_mapping import build_pom_array  # noqa: E402
from yolo_store.conversions.transforms import pose_to_matrix  # noqa: E402
from yolo_store.nodes.yolo import boxes_message  # noqa: E402

FRAMES = 40
REPEATS = 3


def main():
    folder = shared_data('tum_fr1_desk')
    frames = tum.read_frames(folder)
    trajectory = tum.Trajectory.load(os.path.join(folder, 'groundtruth.txt'))
    detector = Detector()
    inputs = []
    for frame in frames[::max(1, len(frames) // FRAMES)][:FRAMES]:
        pose = trajectory.pose_at(frame.stamp)
        if pose is None:
            continue
        rgb = tum.load_rgb(frame.rgb_path)
        header = Header(stamp=genpy.Time.from_sec(frame.stamp), frame_id='camera')
        msg = arrays_to_cloud(depth_to_xyz(tum.load_depth(frame.depth_path), **tum.TUM_FR1_INTRINSICS), rgb, header)
        boxes = boxes_message(detector.detect(rgb), header).bounding_boxes   # not timed
        inputs.append((msg, boxes, pose_to_matrix(*pose)))
    n_boxes = [len(b) for _, b, _ in inputs]
    for estimator in lifting.ESTIMATORS:
        times = []
        for _ in range(REPEATS):
            for msg, boxes, m in inputs:
                start = time.perf_counter()
                xyz, rgb = cloud_to_arrays(msg)
                rgb_to_image(rgb, msg.header, 'rgb8')
                valid = lifting.valid_mask(xyz)
                if not valid.any():
                    raise RuntimeError('empty cloud')
                results = lifting.lift_boxes(xyz, [(b.xmin, b.ymin, b.xmax, b.ymax) for b in boxes], m,
                                             estimator, valid=valid)
                build_pom_array(results, boxes, msg.header, 'map').serialize(_Sink())
                times.append((time.perf_counter() - start) * 1e3)
        print('mapping_ms_median_%s: %.2f' % (estimator, float(np.median(times))))
        print('mapping_ms_p90_%s: %.2f' % (estimator, float(np.percentile(times, 90))))
        print('mapping_ms_min_%s: %.2f' % (estimator, float(np.min(times))))
    print('mapping_boxes_per_cloud_mean: %.1f' % float(np.mean(n_boxes)))


class _Sink:
    """Serialization target: the message is serialized as for publishing, then dropped."""

    def write(self, data):
        pass


if __name__ == '__main__':
    import benchdoc
    with benchdoc.recorded('mapping', 'bench_mapping.py', title='Object mapping'):
        main()
