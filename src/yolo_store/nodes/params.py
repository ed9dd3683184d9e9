"""The one way a node reads its ``~`` parameters (ROS glue of ``yolo_store.params``)."""
import rospy

from yolo_store.params import ParamError, load
from yolo_store.storage.mongo_uri import ServerParamError, params_client_uri, ros_store_values, server_uri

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


def client_uri(mongo, where):
    """The client URI of this node's ``MongoParams`` (``~mongodb_uri``, else mongodb_store's
    ``mongodb_connection_string`` or ``mongodb_host``/``mongodb_port`` in the node's
    namespace, else the default) and which of those it is, for the log; a bad mongodb_store
    parameter is fatal like a bad ``~`` parameter (exit status 2)."""
    store_values = ros_store_values(rospy.get_param)
    try:
        _, source = server_uri(mongo.mongodb_uri, store_values)
        return params_client_uri(mongo, rospy.logerr, rospy.logwarn, store_values), source
    except ServerParamError as e:
        rospy.logfatal('%s: %s', where, e)
        raise SystemExit(EXIT_BAD_PARAMS)
