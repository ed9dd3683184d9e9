"""Checkpoints of a map fused from the history alone (``ObjectMap``, ``ObjectStore``) against
a real database server, no ROS master: a rebuild from the newest checkpoint gives the map
a rebuild of the whole history gives (objects, beliefs, stored documents, replayed
removals) and reads only the messages after it; checkpoints of other fusion parameters,
of a replaced history or cut short by a crash are never used."""
import threading

import genpy
import pymongo.errors
import pytest

import test_fusion
from object_map_rig import ObjectMapRig
from yolo_store.msg import pom_Array, pom_msg
from yolo_store.mapping.fusion import FusionConfig, fuse_all
from yolo_store.storage.history import ArrayHistory, to_document
from yolo_store.storage.object_store import ObjectStore

pytestmark = pytest.mark.db

N = 120
EVERY = 25


def random_history(n, seed):
    """``test_fusion.random_history`` as stored pom_Arrays."""
    arrays = []
    for a in test_fusion.random_history(n, seed):
        msg = pom_Array(message_id=a.message_id)
        msg.header.stamp = genpy.Time(a.header.stamp.secs, a.header.stamp.nsecs)
        msg.header.frame_id = 'map'
        for b in a.msgs:
            m = pom_msg(x=b.x, y=b.y, z=b.z, lx=b.lx, ly=b.ly, lz=b.lz)
            m.header.stamp = genpy.Time(b.header.stamp.secs, b.header.stamp.nsecs)
            m.label.name, m.label.confidence = b.label.name, b.label.confidence
            msg.msgs.append(m)
        arrays.append(msg)
    return arrays


class Rig(ObjectMapRig):
    def fill(self, arrays):
        self.history.insert_many([to_document(a) for a in arrays])

    def map(self, config=None, store=None, **kw):
        kw.setdefault('checkpoint_every', EVERY)
        kw.setdefault('max_arrays_per_update', 30)
        m = self.object_map(config, store, **kw)
        assert m.restore(threading.Event())
        return m

    def fused(self, config=None, store=None, **kw):
        """A map that has fused all of the history there is."""
        m = self.map(config, store, **kw)
        while m.update_once().more:
            pass
        assert m.ready
        return m

    def stored(self):
        """The object and removed documents as stored (without the time they were written)."""
        store = ObjectStore(self.uri)
        try:
            return sorted(({k: v for k, v in d.items() if k != '_meta'} for d in store.collection.find(
                {'kind': {'$in': ['object', 'removed']}})), key=lambda d: (d['kind'], d['_id']))
        finally:
            store.close()


@pytest.fixture
def rig(mongo_server):
    r = Rig(mongo_server.uri)
    yield r
    r.close()


def picture(m):
    """All a rebuilt map is: state, objects with their beliefs, what is left to replay."""
    return (m.fused.state_document(),
            [dict(m.fused.object_document(o.id), **m.tracker.document_fields(o)) for o in m.fused.objects()],
            [d['_id'] for d in m._forgotten])


def full_rebuild(rig, n=N):
    m = rig.fused(rebuild=True, checkpoint_every=0)
    assert m.checkpoint_used is None and m.arrays_read == n
    return picture(m), rig.stored()


def seen_empty(m, index, removed_at):
    """The served object ``index`` leaves ``m`` as the evidence step lets it leave."""
    obj = m.served_objects()[index][0]
    with m.lock:
        m._remove_seen_empty(obj.id, removed_at, 0.05, m.fused.last_message_id)
    m._commit(m.fused.update([]))
    return obj


def test_a_rebuild_from_the_newest_checkpoint_equals_a_full_rebuild_with_the_removals_replayed(rig):
    arrays = random_history(N + 40, seed=21)
    rig.fill(arrays[:60])
    live = rig.fused()
    # A delete and a removal (seen empty) before the checkpoints that follow, kept by them.
    early = live.served_objects()[0][0]
    assert live.submit('delete', early.id) and live.run_commands()
    seen_empty(live, 1, 1000.5)
    rig.fill(arrays[60:100])
    while live.update_once().more:
        pass
    assert [h['checkpoint'] for h in live.object_store.checkpoint_headers()] == [100, 75]
    # Removals recorded at the newest checkpoint's message (after it was taken) and after it.
    seen_empty(live, 1, 1234.5)
    rig.fill(arrays[100:110])
    while live.update_once().more:
        pass
    late = live.served_objects()[-1][0]
    assert live.submit('delete', late.id) and live.run_commands()
    rig.fill(arrays[110:N])
    while live.update_once().more:
        pass

    full, full_stored = full_rebuild(rig)
    assert len([d for d in full_stored if d['kind'] == 'removed']) == 2, 'the seen-empty removals are replayed'
    resumed = rig.fused(rebuild=True)
    assert resumed.checkpoint_used == 100
    assert resumed.arrays_read == N - 100          # only what follows the checkpoint is read
    assert picture(resumed) == full
    assert rig.stored() == full_stored
    # The removals happened in the rebuilt map too: the objects in their places are gone.
    positions = [o.position for o, _, _ in resumed.served_objects()]
    assert early.position not in positions and late.position not in positions

    # The rebuilt map goes on writing checkpoints, with what it was given of the removals.
    rig.fill(arrays[N:])
    while resumed.update_once().more:
        pass
    assert [h['checkpoint'] for h in resumed.object_store.checkpoint_headers()] == [150, 125]
    full, full_stored = full_rebuild(rig, N + 40)
    again = rig.fused(rebuild=True)
    assert again.checkpoint_used == 150 and picture(again) == full and rig.stored() == full_stored


def test_checkpoints_of_other_fusion_parameters_or_a_replaced_history_are_not_used(rig, mongo_server):
    arrays = random_history(N, seed=22)
    rig.fill(arrays)
    rig.fused()
    # Marker scales change what is drawn, not the fusion: the checkpoint is used.
    m = rig.fused(FusionConfig(shape_scale={'cube': 2.0}), rebuild=True)
    assert m.checkpoint_used == 100 and m.arrays_read == N - 100
    for other in (FusionConfig(confidence_threshold=0.5), FusionConfig(min_times_seen=3),
                  FusionConfig(association='thesis')):
        m = rig.fused(other, rebuild=True, checkpoint_every=1000)     # writes none itself
        assert m.checkpoint_used is None and m.arrays_read == N
        assert m.fused.objects() == fuse_all(arrays, other).objects()

    # The history dropped and stored anew, as long as before: other documents under the ids.
    rig.history.collection.drop()
    rig.history.counters.drop()
    rig.history = ArrayHistory(mongo_server.uri)
    replaced = random_history(N, seed=23)
    rig.fill(replaced)
    m = rig.fused(rebuild=True)
    assert m.checkpoint_used is None and m.arrays_read == N
    assert m.fused.objects() == fuse_all(replaced).objects()


class CutShort(ObjectStore):
    """The real store whose connection is lost after the parts of a checkpoint were written,
    before its header (the map process killed between the two writes)."""

    class _Collection:
        def __init__(self, collection):
            self._collection = collection

        def replace_one(self, query, *args, **kwargs):
            if str(query.get('_id', '')).startswith('checkpoint:'):
                raise pymongo.errors.AutoReconnect('connection lost')
            return self._collection.replace_one(query, *args, **kwargs)

        def __getattr__(self, name):
            return getattr(self._collection, name)

    def __init__(self, uri):
        super().__init__(uri)
        self.collection = self._Collection(self.collection)


def test_a_checkpoint_cut_short_is_never_used(rig):
    arrays = random_history(N, seed=24)
    rig.fill(arrays[:60])
    rig.fused()
    rig.fill(arrays[60:])
    cut = rig.fused(store=CutShort(rig.uri))            # fuses on from 60: the checkpoints at 75 and 100 fail
    assert cut.last_message_id == N
    store = ObjectStore(rig.uri)
    assert [h['checkpoint'] for h in store.checkpoint_headers()] == [50, 25]
    assert store.collection.count_documents({'kind': 'checkpoint_part', 'checkpoint': 100}) > 0   # parts, no header
    full, full_stored = full_rebuild(rig)
    m = rig.fused(rebuild=True, checkpoint_every=1000)     # writes none itself
    assert m.checkpoint_used == 50 and m.arrays_read == N - 50
    assert picture(m) == full and rig.stored() == full_stored

    # A header whose parts are not all there (one deleted) is passed over for the older one.
    store.collection.delete_one({'kind': 'checkpoint_part', 'checkpoint': 50, 'part': 'object'})
    m = rig.fused(rebuild=True, checkpoint_every=1000)     # writes none itself
    assert m.checkpoint_used == 25 and m.arrays_read == N - 25
    assert picture(m) == full
    store.close()


def test_a_restored_map_of_the_history_alone_goes_on_writing_checkpoints(rig):
    arrays = random_history(N, seed=25)
    rig.fill(arrays[:40])
    seen_empty(rig.fused(), 0, 1000.5)
    rig.fill(arrays[40:])
    restored = rig.fused()                    # the stored map, fused on from 40
    assert restored.arrays_read == N - 40
    assert [h['checkpoint'] for h in restored.object_store.checkpoint_headers()] == [100, 75]
    full, full_stored = full_rebuild(rig)
    m = rig.fused(rebuild=True)
    assert m.checkpoint_used == 100 and picture(m) == full and rig.stored() == full_stored


def test_a_delete_at_a_checkpoint_at_the_end_of_the_history_is_replayed(rig):
    arrays = random_history(2 * EVERY, seed=26)
    rig.fill(arrays)
    live = rig.fused()
    assert live.object_store.newest_checkpoint() == 2 * EVERY == live.last_message_id
    victim = live.served_objects()[0][0]
    assert live.submit('delete', victim.id) and live.run_commands()     # recorded at the checkpoint's message
    m = rig.fused(rebuild=True)
    assert m.checkpoint_used == 2 * EVERY and m.arrays_read == 0
    assert victim.position not in [o.position for o, _, _ in m.served_objects()]
    assert [o.id for o in m.fused.objects()] == [o.id for o in live.fused.objects()]
