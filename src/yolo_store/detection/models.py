"""Where the detector's files live: ``$YOLO_STORE_MODELS``, else the checkout's
``.build/models`` that ``make setup`` fills."""
import os

DEFAULT_MODEL = 'yolov3-tiny.onnx'
DEFAULT_NAMES = 'coco.names'
MODELS_ENV = 'YOLO_STORE_MODELS'

# Where make setup puts the models of a source checkout (used when $YOLO_STORE_MODELS is unset).
CHECKOUT_MODELS = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', '..', '..', '.build', 'models')


def models_dir():
    """$YOLO_STORE_MODELS, else the checkout's .build/models."""
    return os.environ.get(MODELS_ENV) or os.path.normpath(CHECKOUT_MODELS)


def resolve_model_file(path):
    """``path`` as given when it exists, else looked up in ``models_dir()``."""
    if not path:
        return path
    path = os.path.expanduser(path)
    if os.path.exists(path) or os.path.isabs(path):
        return path
    candidate = os.path.join(models_dir(), path)
    return candidate if os.path.exists(candidate) else path
