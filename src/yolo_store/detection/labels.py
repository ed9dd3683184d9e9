"""Class labels: the darknet spellings the map uses, the COCO spellings accepted as
aliases, and darknet ``.names`` files (no OpenCV, no onnx: fusion and queries use it)."""

# COCO / ultralytics spellings -> darknet spellings (the labels of the map).
COCO_ALIASES = {
    'motorcycle': 'motorbike',
    'airplane': 'aeroplane',
    'couch': 'sofa',
    'potted plant': 'pottedplant',
    'dining table': 'diningtable',
    'tv': 'tvmonitor',
    'tv monitor': 'tvmonitor',
}


def canonical_label(name):
    """Darknet spelling of a class name (COCO spellings are accepted as aliases)."""
    name = ' '.join(str(name).strip().split())
    return COCO_ALIASES.get(name.lower(), name)


def read_names(path):
    """Class names of a darknet ``.names`` file, one per line."""
    with open(path) as f:
        return [line.strip() for line in f if line.strip()]
