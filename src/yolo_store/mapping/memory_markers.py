"""RViz markers of the answers about the past (visualization_msgs, no rospy).

On every ``~query_history`` answer, a trail per object: its sightings as a LINE_STRIP
in time order with a small sphere at each (namespace ``trail``, yellow; orange for an
object no longer in the map); on every ``~query_changes`` answer, the changed objects
highlighted (namespace ``changes``: green sphere where one appeared, red where one
was removed, an orange arrow from the old place to the new one of a move).  Each
answer first deletes the markers of the one before (``Marker.DELETEALL`` per
namespace), so RViz shows the last answer only.
"""
from geometry_msgs.msg import Point, Quaternion, Vector3
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

TRAIL_NS, CHANGES_NS = 'trail', 'changes'
PRESENT, GONE = (1.0, 0.9, 0.0), (1.0, 0.5, 0.0)
CHANGE_COLOURS = {'appeared': (0.0, 0.9, 0.2), 'removed': (0.9, 0.0, 0.0), 'moved': (1.0, 0.5, 0.0)}


def _clear(header, ns):
    return Marker(header=header, ns=ns, id=0, action=Marker.DELETEALL)


def trail_markers(histories, frame_id='map', dot=0.03):
    """MarkerArray of the sightings of ``history_query.ObjectHistory`` objects."""
    header = Header(frame_id=frame_id)
    markers = [_clear(header, TRAIL_NS)]
    for k, h in enumerate(histories):
        points = [Point(*s.position) for s in sorted(h.sightings, key=lambda s: s.stamp_s)]
        if not points:
            continue
        colour = ColorRGBA(*(PRESENT if h.in_map else GONE), 1.0)
        line = Marker(header=header, ns=TRAIL_NS, id=2 * k, type=Marker.LINE_STRIP, action=Marker.ADD,
                      points=points, color=colour, scale=Vector3(dot / 3, 0, 0))
        dots = Marker(header=header, ns=TRAIL_NS, id=2 * k + 1, type=Marker.SPHERE_LIST, action=Marker.ADD,
                      points=points, color=colour, scale=Vector3(dot, dot, dot))
        for m in (line, dots):
            m.pose.orientation = Quaternion(0, 0, 0, 1)
        markers += [line, dots]
    return MarkerArray(markers=markers)


def change_markers(changes, frame_id='map', size=0.12):
    """MarkerArray highlighting ``history_query.Change`` objects."""
    header = Header(frame_id=frame_id)
    markers = [_clear(header, CHANGES_NS)]
    for k, c in enumerate(changes):
        colour = ColorRGBA(*CHANGE_COLOURS.get(c.kind, (1.0, 1.0, 1.0)), 0.8)
        if c.kind == 'moved' and c.from_position is not None:
            m = Marker(header=header, ns=CHANGES_NS, id=k, type=Marker.ARROW, action=Marker.ADD, color=colour,
                       points=[Point(*c.from_position), Point(*c.position)], scale=Vector3(0.02, 0.05, 0.08))
        else:
            m = Marker(header=header, ns=CHANGES_NS, id=k, type=Marker.SPHERE, action=Marker.ADD, color=colour,
                       scale=Vector3(size, size, size))
            m.pose.position = Point(*c.position)
        m.pose.orientation = Quaternion(0, 0, 0, 1)
        markers.append(m)
    return MarkerArray(markers=markers)
