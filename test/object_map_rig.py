"""Maps fused from the history alone (``ObjectMap``) against a real database server: the
maps a test makes, closed with the history it filled."""
from yolo_store.mapping.fusion import FusionConfig
from yolo_store.mapping.object_map import ObjectMap
from yolo_store.storage.history import ArrayHistory
from yolo_store.storage.object_store import ObjectStore


class ObjectMapRig:
    def __init__(self, uri, config=None):
        self.uri = uri
        self.config = config or FusionConfig()
        self.history = ArrayHistory(uri)
        self.made = []

    def object_map(self, config=None, object_store=None, **kw):
        """A new ObjectMap on the rig's database (not yet restored)."""
        m = ObjectMap(config or self.config, ArrayHistory(self.uri), object_store or ObjectStore(self.uri), **kw)
        self.made.append(m)
        return m

    def close(self):
        for m in self.made:
            m.history.close()
            m.object_store.close()
        self.history.close()
