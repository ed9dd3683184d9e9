"""Node ``mongo_server``: runs the local MongoDB-protocol server for one environment.

Started by ``launch/database.launch`` when ``start_server:=true``.  It serves the data
directory ``$ROS_HOME/yolo_store/<environment>`` (one per environment, so objects of
one room never appear in another) on the host and port of ``~mongodb_uri``, restarts
the server if it dies, and stops it with SIGTERM (clean checkpoint) on shutdown.
"""
import rospy
from pymongo.uri_parser import parse_uri

from yolo_store.database_node import default_data_dir
from yolo_store.server import LocalServer, wait_ready

LOCAL_HOSTS = ('127.0.0.1', 'localhost', '::1', '0.0.0.0')


class MongoServerNode:
    def __init__(self):
        uri = rospy.get_param('~mongodb_uri', 'mongodb://127.0.0.1:62345/?directConnection=true')
        environment = rospy.get_param('~environment', 'default')
        data_dir = rospy.get_param('~data_dir', '') or default_data_dir(environment)
        engine = rospy.get_param('~engine', 'auto')
        self.check_period_s = float(rospy.get_param('~check_period_s', 1.0))
        host, port = parse_uri(uri)['nodelist'][0]
        if host not in LOCAL_HOSTS:
            raise ValueError('mongodb_uri %s names host "%s": a local server can only serve this machine '
                             '(use start_server:=false for a remote server)' % (uri, host))
        self.server = LocalServer(data_dir=data_dir, host='127.0.0.1' if host == 'localhost' else host,
                                  port=port, engine=engine)
        self.stopping = False
        self.foreign = False
        try:
            wait_ready(self.server.uri, timeout=0.5)
            # Typically left over from a launch that was killed: the server runs in its
            # own process group so that a terminal Ctrl-C reaches it only through stop().
            self.foreign = True
            rospy.logwarn('mongo_server: a server already answers at %s; using it and not starting one '
                          '(it is not necessarily serving %s)', self.server.uri, self.server.data_dir)
            return
        except TimeoutError:
            pass
        rospy.loginfo('mongo_server: starting the server for environment "%s" (data %s) on %s:%d',
                      environment, self.server.data_dir, self.server.host, port)
        self.server.start(timeout=60.0)
        rospy.loginfo('mongo_server: ready at %s (log %s)', self.server.uri, self.server.log_path)

    def spin(self):
        if self.foreign:
            rospy.spin()
            return
        rate = rospy.Rate(1.0 / self.check_period_s)
        while not rospy.is_shutdown():
            if not self.stopping and not self.server.running():
                rospy.logerr('mongo_server: the server exited with code %s (see %s); restarting it',
                             self.server.proc.returncode, self.server.log_path)
                try:
                    self.server.start(timeout=60.0)
                    rospy.loginfo('mongo_server: ready again at %s', self.server.uri)
                except Exception as e:
                    rospy.logerr('mongo_server: restart failed: %s', e)
            try:
                rate.sleep()
            except rospy.ROSInterruptException:
                break

    def stop(self):
        self.stopping = True
        if self.server.running():
            rospy.loginfo('mongo_server: stopping the server (SIGTERM)')
            self.server.stop()


def main():
    rospy.init_node('mongo_server')
    try:
        node = MongoServerNode()
    except (ValueError, RuntimeError, TimeoutError) as e:
        rospy.logfatal('mongo_server: %s', e)
        raise SystemExit(1)
    rospy.on_shutdown(node.stop)
    node.spin()
