"""Change notification: persisted generation, subscribers after commit only, the watcher."""
import numpy as np
import pytest
from sqlalchemy import event

from storage import open_store


def _grav(store, rig, gz, activate=True):
    return store.add_version(rig, "gravity", 0, {"gravity_C_m_s2": [0.0, 9.81, gz]}, {}, None, "a", "",
                             activate=activate)


def test_generation_counts_activations_and_is_seen_by_another_store(store, rig_id, db):
    other = open_store(db)
    try:
        assert store.generation(rig_id) == 0 and other.generation("bench") == 0
        v1 = _grav(store, rig_id, 0.01)
        assert other.generation(rig_id) == 1
        _grav(store, rig_id, 0.02, activate=False)  # adding without activating changes nothing
        assert other.generation(rig_id) == 1
        v3 = _grav(store, rig_id, 0.03)
        store.activate(v1.id)  # roll back
        assert other.generation(rig_id) == 3
        store.activate(v1.id)  # already active: no change
        assert other.generation(rig_id) == 3
        store.deactivate(rig_id, "gravity")
        assert other.generation(rig_id) == 4
        # the other process's view of the active rig follows too
        other.activate(v3.id)
        assert store.generation(rig_id) == 5
        assert store.active_rig_doc(rig_id)["gravity_C_m_s2"] == [0.0, 9.81, 0.03]
    finally:
        other.close()


def test_subscriber_runs_after_commit(store, rig_id, db):
    seen = []
    observer = open_store(db)  # a separate engine: sees only committed data

    def cb(rig, kind, index, version_id):
        active = observer.active(rig, kind, index)
        seen.append((rig, kind, index, version_id, None if active is None else active.id,
                     observer.generation(rig)))

    unsubscribe = store.subscribe(cb)
    try:
        v = _grav(store, rig_id, 0.01)
        assert seen == [(rig_id, "gravity", 0, v.id, v.id, 1)]  # committed when the callback ran
        w = _grav(store, rig_id, 0.02, activate=False)
        assert len(seen) == 1
        store.activate(w.id)
        store.deactivate(rig_id, "gravity", 0)
        assert seen[1][3:] == (w.id, w.id, 2) and seen[2] == (rig_id, "gravity", 0, None, None, 3)
        # a commit that fails: no callback, nothing changed
        def boom(conn):
            raise RuntimeError("disk on fire")
        event.listen(store.engine, "commit", boom)
        with pytest.raises(RuntimeError, match="disk on fire"):
            store.activate(v.id)
        event.remove(store.engine, "commit", boom)
        assert len(seen) == 3 and observer.active(rig_id, "gravity") is None and observer.generation(rig_id) == 3
        # a failing subscriber does not break the writer or the others
        store.subscribe(lambda *a: 1 / 0)
        store.activate(v.id)
        assert len(seen) == 4 and store.active(rig_id, "gravity").id == v.id
        unsubscribe()
        store.activate(w.id)
        assert len(seen) == 4
    finally:
        observer.close()


def test_watcher_picks_up_activation_from_another_store(store, rig_id, db):
    watcher = store.watch("bench")
    first = watcher.current()
    assert np.allclose(first.gravity_C_m_s2, [0.0, 9.81, 0.0])
    assert watcher.poll() is None
    writer = open_store(db)
    try:
        _grav(writer, rig_id, 0.2)
    finally:
        writer.close()
    new = watcher.poll()
    assert new is not None and np.allclose(new.gravity_C_m_s2, [0.0, 9.81, 0.2])
    assert watcher.poll() is None and watcher.generation == 1
