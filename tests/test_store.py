"""The chunk store never returns what is not its own (mpajax._store; docs/sweep.md, "The chunk store").

A cheap NumPy grid function stands in for the stability / Lyapunov grids: these tests pin the store's
checks (spec, content hash, torn files, indices, concurrent writers), not any physics.
"""

import io
import json
import threading
import types

import numpy as np
import pytest

from mpajax._store import StoreError, _digest, map_rows, spec_key  # noqa: F401 - spec_key: public helper

OM, SG = np.linspace(0.0, 1.0, 4), np.linspace(-1.0, 1.0, 3)
FIELDS = ("a", "b")


def grid(scale=1.0, calls=None, pause=None):
    def fn(om, sg):
        if calls is not None:
            calls.append(om.copy())
        if pause is not None:
            pause()
        a = scale * (om[:, None] + 10 * sg[None, :])
        return types.SimpleNamespace(a=a, b=np.stack([a, -a], -1))
    return fn


def run(store, *, scale=1.0, spec=None, calls=None, om=OM, stream=None, pause=None):
    stream = io.StringIO() if stream is None else stream
    r = map_rows(grid(scale, calls, pause), om, SG, FIELDS, chunks=4, store=store, spec=spec or {"scale": scale},
                 what="test map", tag="t", stream=stream)
    return r, stream.getvalue()


def fresh(scale=1.0, om=OM):
    return map_rows(grid(scale), om, SG, FIELDS, chunks=4, stream=io.StringIO())


def same(r, ref):
    for k in FIELDS:
        np.testing.assert_array_equal(r[k], ref[k], err_msg=k)


def chunks(store):
    return sorted(store.glob("c*.npz"))


def test_resume_reuses_only_verified_chunks(tmp_path):
    store, calls = tmp_path / "s", []
    ref, _ = run(store)
    assert len(chunks(store)) == 4 and (store / "manifest.json").exists()
    same(ref, fresh())
    again, text = run(store, calls=calls)
    assert calls == [] and "store:" not in text  # all four blocks loaded, nothing reported
    same(again, ref)


def test_lost_manifest_rebuilt_from_own_chunks_refused_for_another_grid(tmp_path):
    store = tmp_path / "s"
    ref, _ = run(store)
    (store / "manifest.json").unlink()
    om2 = np.linspace(5.0, 6.0, 4)  # the case: another grid into the same store
    with pytest.raises(StoreError, match="no manifest.json.*different test map.*omega"):
        run(store, om=om2)
    with pytest.raises(StoreError, match="different test map .*scale"):  # other parameters too
        run(store, scale=2.0)
    calls = []
    again, text = run(store, calls=calls)
    assert calls == [] and "was missing: rebuilt" in text
    same(again, ref)
    with pytest.raises(StoreError, match="holds a different test map \\(omega differs\\)"):
        run(store, om=om2)  # the rebuilt manifest refuses the other grid as well


def _rewrite(f, **changes):
    with np.load(f) as z:
        d = {k: z[k] for k in z.files}
    d.update(changes)
    np.savez(f, **d)
    return d


def test_altered_chunk_is_reported_and_recomputed(tmp_path):
    store = tmp_path / "s"
    run(store)
    f = chunks(store)[1]
    with np.load(f) as z:
        a = z["a"] + 1.0
    _rewrite(f, a=a)  # changed values, the old content hash kept
    calls = []
    r, text = run(store, calls=calls)
    assert len(calls) == 1 and f"chunk {f.name} fails its content hash" in text
    assert (store / (f.name + ".rejected")).exists()
    same(r, fresh())


def test_self_consistent_rewrite_fails_the_recorded_hash(tmp_path):
    store = tmp_path / "s"
    run(store)
    f = chunks(store)[2]
    with np.load(f) as z:
        index, a, b = z["index"], z["a"] * 3, z["b"]
    _rewrite(f, a=a, _digest=np.array(_digest(index, {"a": a, "b": b})))  # a rewrite that fixed its own hash
    r, text = run(store)
    assert "does not match the content hash recorded" in text
    same(r, fresh())


def test_torn_chunk_reported(tmp_path):
    store = tmp_path / "s"
    run(store)
    f = chunks(store)[0]
    f.write_bytes(f.read_bytes()[:100])  # torn
    (store / "cgarbage.npz").write_bytes(b"torn")
    r, text = run(store)
    assert f"chunk {f.name} is torn or unreadable" in text and "chunk cgarbage.npz is torn" in text
    same(r, fresh())


def test_foreign_chunk_rejected(tmp_path):
    other, store = tmp_path / "other", tmp_path / "s"
    run(other, scale=5.0)
    run(store)
    f = chunks(store)[3]
    f.write_bytes(chunks(other)[3].read_bytes())  # another run's chunk for the same cells
    extra = store / "c000000099-000000100.npz"
    extra.write_bytes(chunks(other)[0].read_bytes())
    r, text = run(store)
    assert f"chunk {f.name} belongs to a different test map" in text and extra.name in text
    same(r, fresh())


def test_out_of_range_index_rejected(tmp_path):
    store = tmp_path / "s"
    run(store)
    f = chunks(store)[0]
    with np.load(f) as z:
        a, b, key, spec = z["a"], z["b"], z["_key"], z["_spec"]
    index = np.arange(100, 100 + a.shape[0])
    bad = store / "c000000100-000000102.npz"
    np.savez(bad, index=index, a=a, b=b, _key=key, _spec=spec, _digest=np.array(_digest(index, {"a": a, "b": b})))
    r, text = run(store)
    assert "holds cell indices outside 0..11" in text
    same(r, fresh())


def test_truncated_manifest_names_the_file(tmp_path):
    store = tmp_path / "s"
    run(store)
    man = store / "manifest.json"
    man.write_text(man.read_text()[:20])
    with pytest.raises(StoreError, match=f"{man}: unreadable store manifest.*remove it to rebuild"):
        run(store)
    man.unlink()
    same(run(store)[0], fresh())  # rebuilt from the chunks


def test_old_format_store_refused(tmp_path):
    store = tmp_path / "s"
    store.mkdir()
    (store / "manifest.json").write_text(json.dumps({"key": "abc", "n_cells": 12}))
    with pytest.raises(StoreError, match="format 1"):
        run(store)


def test_two_concurrent_runs_into_one_store(tmp_path):
    """Two writers of one spec at once both return the fresh answer; a writer of another spec started
    at the same time is refused, never served the other's cells."""
    store = tmp_path / "s"
    barrier = threading.Barrier(2)
    results, errors = {}, {}

    def writer(name, scale):
        try:
            barrier.wait()
            results[name] = run(store, scale=scale, pause=lambda: threading.Event().wait(0.01))[0]
        except Exception as e:  # noqa: BLE001 - recorded for the assertions
            errors[name] = e

    ts = [threading.Thread(target=writer, args=(n, 1.0)) for n in ("x", "y")]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert not errors
    for r in results.values():
        same(r, fresh())
    lines = (store / "hashes.jsonl").read_text().splitlines()
    assert all(json.loads(line)["file"].startswith("c") for line in lines)  # no interleaved, torn records
    barrier = threading.Barrier(2)
    results.clear()
    ts = [threading.Thread(target=writer, args=(n, s)) for n, s in (("same", 1.0), ("other", 2.0))]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert isinstance(errors.get("other"), StoreError) and "different test map" in str(errors["other"])
    same(results["same"], fresh())


def test_store_path_that_is_a_file(tmp_path):
    f = tmp_path / "s"
    f.write_text("x")
    with pytest.raises(StoreError, match="exists and is not a folder"):
        run(f)
