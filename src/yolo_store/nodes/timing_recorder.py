"""Records yolo_store/StageTiming messages to a CSV file (ROS glue of timing_report)."""
import rospy

from yolo_store.msg import StageTiming
from yolo_store.evaluation.timing import CsvWriter, rows_of_message


class TimingRecorder:
    """Subscribes to the timing topic and appends every message's rows to a CSV."""

    def __init__(self, path, topic='timing'):
        self.writer = CsvWriter(path)
        self.rows = []
        self.messages = 0
        self.per_node = {}
        self.sub = rospy.Subscriber(topic, StageTiming, self._on_timing, queue_size=1000)

    def _on_timing(self, msg):
        rows = rows_of_message(msg)
        if len(msg.stages) != len(msg.ms):
            rospy.logwarn('timing message of %s has %d stages but %d durations; using the first %d',
                          msg.node, len(msg.stages), len(msg.ms), len(rows))
        self.rows.extend(rows)
        self.messages += 1
        node = msg.node.strip('/')
        self.per_node[node] = self.per_node.get(node, 0) + 1
        self.writer.write(rows)

    def close(self):
        self.sub.unregister()
        self.writer.close()


def record(path, topic='timing'):
    """Record until shutdown (Ctrl-C); returns the rows."""
    rospy.init_node('timing_recorder', anonymous=True)
    rec = TimingRecorder(path, topic)
    rospy.loginfo('timing_report: recording %s to %s (Ctrl-C to stop)', topic, path)
    rospy.spin()
    rec.close()
    return rec.rows


def stage_timing(stamp, frame_id, message_id, stages):
    """A StageTiming of this node: ``stages`` a list of (name, ms)."""
    t = StageTiming()
    t.header.stamp = stamp
    t.header.frame_id = frame_id
    t.node = rospy.get_name()
    t.message_id = int(message_id)
    t.stages = [name for name, _ in stages]
    t.ms = [float(ms) for _, ms in stages]
    return t
