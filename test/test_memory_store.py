"""The map's memory over a real database server, no ROS: an object's history from the
boxes the map fused and, for a map restored at start-up, from the stored arrays."""
import threading

import pytest

from test_object_map_core import PLACES, Stores, cups_array
from yolo_store.mapping.memory import MapMemory, NotReady
from yolo_store.mapping.query import QueryError


def test_history_from_the_log_and_from_the_stored_arrays_of_a_restored_map(mongo_server):
    stores = Stores(mongo_server.uri)
    try:
        for seq in range(3):
            stores.history.insert(cups_array(seq))
        fused_here = stores.object_map()
        memory = MapMemory(fused_here, clock=lambda: 1700000000 + 100)
        with pytest.raises(NotReady, match='map not loaded yet'):
            memory.history('cup')
        assert fused_here.restore(threading.Event())
        fused_here.update_once()
        histories, message = memory.history('mug')
        assert message == 'cup: %d in the map, 0 gone' % len(PLACES)
        assert [len(h.sightings) for h in histories] == [3] * len(PLACES)
        assert [s.stamp_s for s in histories[0].sightings] == [1700000002, 1700000001, 1700000000]
        # A map restored from its stored state has fused nothing: the sightings come from the arrays.
        restored = stores.object_map()
        again = MapMemory(restored)
        assert restored.restore(threading.Event()) and restored.ready and len(again.log) == 0
        histories2, _ = again.history('cup')
        assert [(s.message_id, s.position) for s in histories2[0].sightings] == \
            [(s.message_id, s.position) for s in histories[0].sightings]
        assert histories2[0].complete
        with pytest.raises(QueryError, match="unknown label 'cupp'; did you mean: cup"):
            again.history('cupp')
        with pytest.raises(QueryError, match='no object with id 99 in the map or among the removed ones'):
            again.history('99')
    finally:
        stores.close()
