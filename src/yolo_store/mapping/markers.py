"""RViz markers of the fused object map (visualization_msgs, no rospy).

Each object gets a shape marker (namespace ``objects``: CUBE green, SPHERE red,
CYLINDER blue, as in the thesis) and a TEXT_VIEW_FACING label ``class (weight)``
above it (namespace ``labels``), both with the object's id as marker id, so a
marker follows its object through every update.  Objects that left the map get a
DELETE for each of their markers; the DELETEs stay in the next few published
arrays, so a subscriber that missed one update keeps no ghost.
"""
from geometry_msgs.msg import Point, Quaternion, Vector3
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

SHAPE_TYPES = {'cube': Marker.CUBE, 'sphere': Marker.SPHERE, 'cylinder': Marker.CYLINDER}
SHAPE_COLOURS = {'cube': (0.0, 0.8, 0.0), 'sphere': (0.9, 0.0, 0.0), 'cylinder': (0.0, 0.2, 1.0)}
SHAPE_NS, LABEL_NS = 'objects', 'labels'
# RViz refuses markers with a zero scale; a box lifted from one point has no extent.
MIN_SCALE = 0.01


def label_text(obj):
    return '%s (%g)' % (obj.label, obj.weight)


class MarkerBuilder:
    """Builds the MarkerArray of a map; remembers what it published for the DELETEs."""

    def __init__(self, frame_id='map', shape_scale=None, alpha=0.6, text_height=0.06,
                 text_offset=0.05, delete_repeats=5):
        self.frame_id = frame_id
        self.shape_scale = dict(shape_scale or {})
        self.alpha = float(alpha)
        self.text_height = float(text_height)
        self.text_offset = float(text_offset)
        self.delete_repeats = int(delete_repeats)
        self._shown = set()        # object ids with markers in RViz
        self._deleting = {}        # object id -> DELETE publishes still to send

    def build(self, objects, shape_of, stamp=None):
        """MarkerArray for ``objects`` (FusedObject-like), ``shape_of(obj)`` -> shape name."""
        header = Header(frame_id=self.frame_id)
        if stamp is not None:
            header.stamp = stamp
        current = {o.id for o in objects}
        for gone in self._shown - current:
            self._deleting[gone] = self.delete_repeats
        for back in current & set(self._deleting):
            del self._deleting[back]
        self._shown = current
        markers = []
        for obj in sorted(objects, key=lambda o: o.id):
            markers += self.object_markers(obj, shape_of(obj), header)
        for object_id in sorted(self._deleting):
            for ns in (SHAPE_NS, LABEL_NS):
                markers.append(Marker(header=header, ns=ns, id=object_id, action=Marker.DELETE))
            self._deleting[object_id] -= 1
            if self._deleting[object_id] <= 0:
                del self._deleting[object_id]
        return MarkerArray(markers=markers)

    def object_markers(self, obj, shape, header):
        factor = self.shape_scale.get(shape, 1.0)
        scale = [max(MIN_SCALE, s * factor) for s in obj.size]
        x, y, z = obj.position
        r, g, b = SHAPE_COLOURS[shape]
        body = Marker(header=header, ns=SHAPE_NS, id=obj.id, type=SHAPE_TYPES[shape], action=Marker.ADD)
        body.pose.position = Point(x, y, z)
        body.pose.orientation = Quaternion(0, 0, 0, 1)
        body.scale = Vector3(*scale)
        body.color = ColorRGBA(r, g, b, self.alpha)
        text = Marker(header=header, ns=LABEL_NS, id=obj.id, type=Marker.TEXT_VIEW_FACING, action=Marker.ADD)
        text.pose.position = Point(x, y, z + scale[2] / 2.0 + self.text_offset)
        text.pose.orientation = Quaternion(0, 0, 0, 1)
        text.scale = Vector3(0, 0, self.text_height)
        text.color = ColorRGBA(1.0, 1.0, 1.0, 1.0)
        text.text = label_text(obj)
        return [body, text]
