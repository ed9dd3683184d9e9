"""Plausible physical sizes of the COCO classes (no rospy, no OpenCV).

Per class, in metres:

``extent``  (min, typical, max) of the object's largest extent (its longest side);
``height``  (min, max) of its vertical extent in any pose it rests in (a book or a
            phone lying flat, a laptop closed), so ``min`` is the lowest and ``max``
            the highest it can be;
``width``   the typical narrower horizontal side in its usual pose (a mug's diameter,
            a chair's seat, a keyboard's depth): about how close two of them can stand.

The lifting uses them to tell an object from what is seen through or behind it (a
slatted chair before a cabinet: the cabinet seen in the chair's box is too big to be
the chair, or the chair is nearer); the fusion to keep one object of a class from
splitting where its surface point moves with the view (two cups cannot stand closer
than about their size).

Sources: manufacturers' dimension sheets of common household products and the usual
furniture sizes (office chairs after EN 1335, tables 0.72-0.76 m high after EN 1730 /
ergonomic guides, 104-key keyboards about 0.44 m, 13-17 inch laptops 0.30-0.42 m,
19-32 inch monitors 0.42-0.75 m wide), rounded outward: a range spans the common
products of the class, not one model.  Outdoor classes (vehicles, animals) are
given wide ranges; a household robot rarely sees them, and a wrong size only costs
the rule its effect there.
"""
import math
from dataclasses import dataclass


@dataclass(frozen=True)
class ClassSize:
    min_extent: float
    typical_extent: float
    max_extent: float
    min_height: float
    max_height: float
    typical_width: float     # the narrower horizontal side in its usual pose

    @property
    def typical_depth(self):
        """How deep a typical one of the class is, seen from any side: the diagonal of a
        square footprint of its typical width (a chair 0.64 m, a laptop 0.34 m)."""
        return self.typical_width * math.sqrt(2)


def _s(extent, height, width):
    (lo, typ, hi), (hlo, hhi) = extent, height
    return ClassSize(lo, typ, hi, hlo, hhi, width)


# label (darknet spelling): ((min, typical, max) largest extent, (min, max) height, typical width)
CLASS_SIZES = {
    'person': _s((0.4, 1.7, 2.1), (0.3, 2.1), 0.45),          # children to adults, sitting or lying
    'bicycle': _s((1.0, 1.7, 2.0), (0.5, 1.2), 0.6),         # children's to adult frames
    'car': _s((2.5, 4.5, 6.0), (1.2, 2.2), 1.8),
    'motorbike': _s((1.5, 2.1, 2.6), (0.9, 1.5), 0.8),
    'aeroplane': _s((5.0, 40.0, 80.0), (2.0, 25.0), 30.0),
    'bus': _s((6.0, 12.0, 20.0), (2.5, 4.5), 2.5),
    'train': _s((10.0, 25.0, 200.0), (3.0, 5.0), 3.0),
    'truck': _s((4.0, 8.0, 20.0), (2.0, 4.5), 2.5),
    'boat': _s((2.0, 6.0, 50.0), (0.5, 20.0), 2.0),
    'traffic light': _s((0.3, 0.9, 1.2), (0.3, 1.2), 0.3),
    'fire hydrant': _s((0.4, 0.7, 1.0), (0.4, 1.0), 0.3),
    'stop sign': _s((0.5, 0.75, 1.2), (0.5, 1.2), 0.05),
    'parking meter': _s((0.3, 1.5, 1.8), (0.3, 1.8), 0.3),
    'bench': _s((0.8, 1.5, 3.0), (0.4, 1.0), 0.5),
    'bird': _s((0.08, 0.25, 1.0), (0.05, 1.0), 0.1),
    'cat': _s((0.3, 0.5, 0.8), (0.1, 0.4), 0.15),             # body length; curled up or standing
    'dog': _s((0.25, 0.7, 1.2), (0.15, 0.9), 0.25),
    'horse': _s((1.5, 2.4, 3.0), (1.0, 2.0), 0.5),
    'sheep': _s((0.8, 1.3, 1.8), (0.5, 1.2), 0.4),
    'cow': _s((1.5, 2.3, 3.0), (1.0, 1.8), 0.6),
    'elephant': _s((3.0, 6.0, 8.0), (2.0, 4.0), 1.5),
    'bear': _s((1.0, 2.0, 3.0), (0.6, 3.0), 0.7),
    'zebra': _s((1.8, 2.4, 3.0), (1.1, 1.6), 0.5),
    'giraffe': _s((3.0, 5.0, 6.0), (3.0, 6.0), 0.8),
    'backpack': _s((0.3, 0.45, 0.7), (0.1, 0.7), 0.2),       # lying flat or standing
    'umbrella': _s((0.25, 1.0, 2.5), (0.05, 2.5), 0.08),      # folded to a patio umbrella
    'handbag': _s((0.2, 0.35, 0.6), (0.05, 0.6), 0.12),
    'tie': _s((0.3, 1.4, 1.6), (0.005, 1.6), 0.08),
    'suitcase': _s((0.4, 0.65, 0.9), (0.2, 0.9), 0.25),
    'frisbee': _s((0.15, 0.27, 0.3), (0.02, 0.3), 0.27),
    'skis': _s((1.0, 1.7, 2.1), (0.05, 2.1), 0.1),
    'snowboard': _s((1.0, 1.5, 1.8), (0.05, 1.8), 0.28),
    'sports ball': _s((0.04, 0.22, 0.3), (0.04, 0.3), 0.22),  # tennis ball to basketball
    'kite': _s((0.5, 1.0, 3.0), (0.05, 3.0), 0.6),
    'baseball bat': _s((0.6, 0.85, 1.1), (0.05, 1.1), 0.07),
    'baseball glove': _s((0.2, 0.3, 0.35), (0.08, 0.35), 0.2),
    'skateboard': _s((0.55, 0.8, 1.2), (0.08, 1.2), 0.2),
    'surfboard': _s((1.5, 2.2, 3.5), (0.05, 3.5), 0.55),
    'tennis racket': _s((0.55, 0.68, 0.75), (0.02, 0.75), 0.27),
    'bottle': _s((0.1, 0.25, 0.4), (0.05, 0.4), 0.07),        # 0.2 l to 2 l; lying or standing
    'wine glass': _s((0.12, 0.2, 0.3), (0.06, 0.3), 0.08),
    'cup': _s((0.05, 0.1, 0.18), (0.04, 0.18), 0.08),         # espresso cup to a large mug (handle included)
    'fork': _s((0.12, 0.19, 0.25), (0.005, 0.25), 0.025),
    'knife': _s((0.1, 0.22, 0.4), (0.005, 0.4), 0.025),
    'spoon': _s((0.1, 0.17, 0.25), (0.005, 0.25), 0.04),
    'bowl': _s((0.08, 0.18, 0.4), (0.03, 0.2), 0.18),
    'banana': _s((0.1, 0.19, 0.3), (0.03, 0.3), 0.04),
    'apple': _s((0.05, 0.08, 0.11), (0.05, 0.11), 0.08),
    'sandwich': _s((0.08, 0.15, 0.3), (0.02, 0.15), 0.1),
    'orange': _s((0.05, 0.08, 0.11), (0.05, 0.11), 0.08),
    'broccoli': _s((0.08, 0.15, 0.3), (0.05, 0.3), 0.12),
    'carrot': _s((0.08, 0.18, 0.3), (0.02, 0.3), 0.03),
    'hot dog': _s((0.12, 0.18, 0.3), (0.03, 0.3), 0.05),
    'pizza': _s((0.15, 0.32, 0.5), (0.01, 0.5), 0.32),
    'donut': _s((0.06, 0.09, 0.15), (0.02, 0.15), 0.09),
    'cake': _s((0.08, 0.25, 0.5), (0.04, 0.4), 0.25),
    'chair': _s((0.4, 0.9, 1.3), (0.45, 1.3), 0.45),          # stools and dining chairs to high-backed office chairs
    'sofa': _s((0.8, 2.0, 3.5), (0.6, 1.2), 0.9),            # armchairs to corner sofas
    'pottedplant': _s((0.1, 0.5, 2.0), (0.08, 2.0), 0.3),
    'bed': _s((1.4, 2.0, 2.4), (0.2, 1.5), 1.4),
    'diningtable': _s((0.5, 1.6, 3.0), (0.4, 1.1), 0.8),     # side tables to long tables; coffee to bar height
    'toilet': _s((0.5, 0.7, 0.85), (0.35, 0.85), 0.38),
    'tvmonitor': _s((0.3, 0.6, 1.9), (0.2, 1.1), 0.2),       # 13 inch monitors to 85 inch TVs
    'laptop': _s((0.25, 0.35, 0.45), (0.01, 0.35), 0.24),     # closed (flat) or open
    'mouse': _s((0.06, 0.11, 0.14), (0.02, 0.06), 0.06),
    'remote': _s((0.1, 0.18, 0.3), (0.015, 0.3), 0.05),
    'keyboard': _s((0.25, 0.44, 0.55), (0.015, 0.06), 0.14),  # compact to full size, lying on a desk
    'cell phone': _s((0.1, 0.15, 0.2), (0.006, 0.2), 0.07),
    'microwave': _s((0.35, 0.5, 0.65), (0.22, 0.45), 0.4),
    'oven': _s((0.45, 0.6, 0.95), (0.35, 0.95), 0.6),
    'toaster': _s((0.2, 0.3, 0.45), (0.15, 0.3), 0.18),
    'sink': _s((0.3, 0.6, 1.2), (0.12, 0.35), 0.45),          # the basin; a vanity's cabinet is not the sink
    'refrigerator': _s((0.5, 1.8, 2.1), (0.5, 2.1), 0.6),    # under-counter to tall fridges
    'book': _s((0.1, 0.24, 0.45), (0.005, 0.45), 0.16),       # paperback to atlas; lying or standing
    'clock': _s((0.1, 0.3, 0.6), (0.05, 0.6), 0.1),
    'vase': _s((0.1, 0.3, 0.8), (0.08, 0.8), 0.12),
    'scissors': _s((0.1, 0.2, 0.3), (0.005, 0.3), 0.08),
    'teddy bear': _s((0.15, 0.35, 1.2), (0.1, 1.2), 0.2),
    'hair drier': _s((0.15, 0.25, 0.35), (0.05, 0.35), 0.08),
    'toothbrush': _s((0.15, 0.19, 0.22), (0.01, 0.22), 0.02),
}


def size_of(label):
    """The ClassSize of a label (darknet spelling), None for a class the table lacks."""
    return CLASS_SIZES.get(label)
