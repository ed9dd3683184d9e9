"""``ObjectMapClient``: the object_map node's services from Python, as mongodb_store's
``MessageStoreProxy`` is for its message store.

    client = ObjectMapClient()                  # the node /object_map
    cups = client.query(label='cup').objects    # yolo_store/MapObject messages
    everything = client.get_objects()
    client.delete(cups[0].id)
    client.history('cup').histories             # sightings and removals, in words
    client.changes('2h').lines                  # appeared, moved, removed since then

Every call waits up to ``timeout`` seconds for the service to exist and for the map
to be loaded (the node answers "map not loaded yet (...)" until then) and raises
``MapNotReady`` after that; a refused question (a bad mode, an unknown id) comes back
as the service's reply (``success`` false, ``message`` saying why).
"""
import time

import rospy
from geometry_msgs.msg import Point

from yolo_store.mapping.object_map import NOT_LOADED   # the start of the node's answers before the map is loaded
from yolo_store.srv import (ClearMap, DeleteObject, GetObjects, QueryChanges, QueryHistory, QueryObjects,
                            QueryObjectsRequest)

POLL_S = 0.1


class MapNotReady(RuntimeError):
    """The service is not there, or the map not loaded, within the timeout."""


class ObjectMapClient:
    def __init__(self, node='object_map', timeout=10.0):
        self.node = node.rstrip('/')
        self.timeout = float(timeout)
        self._proxies = {}

    def service(self, name):
        return self.node + '/' + name

    def _proxy(self, name, srv_type):
        if name not in self._proxies:
            self._proxies[name] = rospy.ServiceProxy(self.service(name), srv_type)
        return self._proxies[name]

    def _call(self, name, srv_type, refused, *args, **kwargs):
        """The reply of a call once the map is loaded; ``refused(reply)`` says whether a
        reply is the node's "not loaded yet"."""
        deadline = time.monotonic() + self.timeout
        try:
            rospy.wait_for_service(self.service(name), timeout=max(self.timeout, 0.001))
        except rospy.ROSException:
            raise MapNotReady('service %s is not available (waited %.1f s): is the object_map node '
                              'running? (roslaunch yolo_store yolo_store.launch)'
                              % (self.service(name), self.timeout))
        while True:
            try:
                reply = self._proxy(name, srv_type)(*args, **kwargs)
                why = refused(reply)
            except rospy.ServiceException as e:
                if NOT_LOADED not in str(e):
                    raise
                why = str(e)
                why = why[why.index(NOT_LOADED):]
            if not why:
                return reply
            if time.monotonic() >= deadline:
                raise MapNotReady('%s: %s (waited %.1f s)' % (self.service(name), why, self.timeout))
            time.sleep(POLL_S)

    @staticmethod
    def _not_loaded(reply):
        return reply.message if not reply.success and reply.message.startswith(NOT_LOADED) else ''

    def get_objects(self, include_removed=False):
        """The objects of the map (yolo_store/MapObject), with ``include_removed`` also
        those that left it on evidence (``removed`` true)."""
        return self._call('get_objects', GetObjects, lambda _r: '', include_removed).objects

    def query(self, mode='label', label='', point=(0.0, 0.0, 0.0), radius=0.0, k=0, reference_label='',
              support_label=''):
        """A QueryObjects reply (``success``, ``message``, ``objects``, ``distances``,
        ``places``); ``support_label``: only objects on an object of that label (or on a
        "surface", the "floor")."""
        req = QueryObjectsRequest(mode=mode, label=label, point=Point(*point), radius=radius, k=k,
                                  reference_label=reference_label, support_label=support_label)
        return self._call('query_objects', QueryObjects, self._not_loaded, req)

    def history(self, target, limit=0):
        """A QueryHistory reply for an object id or a label: ``objects`` (removed ones
        with ``removed``), ``histories`` (text), the sightings."""
        return self._call('query_history', QueryHistory, self._not_loaded, str(target), int(limit))

    def changes(self, since):
        """A QueryChanges reply: what appeared, moved or was removed since ``since``
        ("2h", "30min", an ISO time)."""
        return self._call('query_changes', QueryChanges, self._not_loaded, str(since))

    def delete(self, object_id):
        """Move one object to the trash: a DeleteObject reply (``success``, ``message``)."""
        return self._call('delete_object', DeleteObject, self._not_loaded, int(object_id))

    def clear(self):
        """Move every object to the trash: a ClearMap reply (``success``, ``removed``, ``message``)."""
        return self._call('clear_map', ClearMap, self._not_loaded)
