"""Where the detector's files live, looked up in this order (doc/detector.md):

1. ``$YOLO_STORE_MODELS`` when set (``.build/setup.bash`` sets it for a source checkout);
2. the checkout's ``.build/models`` that ``make setup`` fills, only when this module runs
   from a source checkout (a devel space; never from an install space);
3. ``$ROS_HOME/yolo_store/models`` (default ``~/.ros/yolo_store/models``), the home of the
   models for an install space, filled by ``rosrun yolo_store fetch_models``.
"""
import os

DEFAULT_MODEL = 'yolov3-tiny.onnx'
DEFAULT_NAMES = 'coco.names'
MODELS_ENV = 'YOLO_STORE_MODELS'

# The source checkout this module is in (src/yolo_store/detection/models.py), if it is in one;
# realpath: the devel space reaches the sources through the workspace's links (tools/setup.sh).
_CHECKOUT = os.path.normpath(os.path.join(os.path.dirname(os.path.realpath(__file__)), '..', '..', '..'))
# Where make setup puts the models of a source checkout.
CHECKOUT_MODELS = os.path.join(_CHECKOUT, '.build', 'models')


def in_checkout():
    """Whether this module runs from a source checkout (not from an install space)."""
    return (os.path.isfile(os.path.join(_CHECKOUT, 'package.xml'))
            and os.path.isfile(os.path.join(_CHECKOUT, 'src', 'yolo_store', 'detection', 'models.py')))


def ros_home():
    """$ROS_HOME, else ~/.ros (as roslaunch and rospy use it)."""
    return os.environ.get('ROS_HOME') or os.path.join(os.path.expanduser('~'), '.ros')


def user_models_dir():
    """$ROS_HOME/yolo_store/models: what ``rosrun yolo_store fetch_models`` fills."""
    return os.path.join(ros_home(), 'yolo_store', 'models')


def search_path():
    """[(folder, where it comes from)] in lookup order (see the module doc)."""
    places = []
    if os.environ.get(MODELS_ENV):
        places.append((os.path.expanduser(os.environ[MODELS_ENV]), '$' + MODELS_ENV))
    if in_checkout():
        places.append((CHECKOUT_MODELS, 'source checkout, make setup'))
    places.append((user_models_dir(), '$ROS_HOME/yolo_store/models, rosrun yolo_store fetch_models'))
    return places


def describe_search_path():
    """The places looked in, for error messages: "A ($YOLO_STORE_MODELS), B (...)"."""
    text = ', '.join('%s (%s)' % place for place in search_path())
    if not os.environ.get(MODELS_ENV):
        text += '; $%s is not set' % MODELS_ENV
    return text


def models_dir():
    """The first folder of the search path that holds the default model, else the first one."""
    places = [d for d, _ in search_path()]
    for d in places:
        if os.path.isfile(os.path.join(d, DEFAULT_MODEL)):
            return d
    return places[0]


def resolve_model_file(path):
    """``path`` as given when it exists, else the first of the search path that has it."""
    if not path:
        return path
    path = os.path.expanduser(path)
    if os.path.exists(path) or os.path.isabs(path):
        return path
    for d, _ in search_path():
        candidate = os.path.join(d, path)
        if os.path.exists(candidate):
            return candidate
    return path
