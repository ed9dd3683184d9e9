"""The one way a node reads its ``~`` parameters (ROS glue of ``yolo_store.params``)."""
import rospy

from yolo_store.params import ParamError, load

EXIT_BAD_PARAMS = 2


def private_params():
    """Every private parameter of this node (``rospy.get_param('~')``), {} when it has none."""
    try:
        values = rospy.get_param('~')
    except KeyError:
        return {}
    return values if isinstance(values, dict) else {}


def load_params(cls, where):
    """This node's ``~`` parameters as an instance of the dataclass ``cls``; an unknown or
    renamed key or a bad value is one fatal log line naming node, key and problem, and
    exit status 2."""
    try:
        return load(cls, private_params(), where)
    except ParamError as e:
        rospy.logfatal('%s', e)
        raise SystemExit(EXIT_BAD_PARAMS)
