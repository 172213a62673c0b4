"""The chunk store behind every resumable map (the sweep, the stability and Lyapunov maps).

A store is a folder: ``manifest.json`` (what the results are of: the spec, its key), ``hashes.jsonl``
(one line per chunk written: its file name and content hash, appended under the store's lock) and chunk
files ``c<first>-<last>.npz`` (cell ``index``, the per-cell arrays, and the spec's key, the spec and the
content hash). Reuse is checked, never assumed (docs/sweep.md, "The chunk store"):

- a manifest of another spec refuses the store, naming what differs;
- a lost manifest is rebuilt from chunks that carry the same spec; chunks of another spec refuse the store;
- a chunk that is torn, fails its content hash (its own, or the one recorded in ``hashes.jsonl``), carries
  another spec, or holds indices outside the grid is reported on ``stream``, renamed ``*.rejected`` and
  its cells recomputed;
- two runs writing into one store at once are safe: chunks appear by atomic rename, the manifest and the
  hash journal change only under an exclusive lock (``fcntl.flock`` on ``.lock``).

``gather`` returns only cells of verified chunks and refuses while any cell is missing.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import sys
import time
from pathlib import Path

import jax
import numpy as np

from ._io import atomic_path

__all__ = ["StoreError", "Progress", "clock_time", "map_rows", "spec_key"]

FORMAT = 2  # of the store folder; 1: manifest with a key only, chunks without spec or hash
_META = ("_key", "_spec", "_digest")  # chunk entries beside index and the per-cell arrays


class StoreError(ValueError):
    """A store that cannot be used for this run (a ValueError: bad input, reported on one line)."""


def spec_key(spec: dict) -> str:
    """The key of a JSON-ready spec: sha256 of its canonical JSON."""
    return hashlib.sha256(_canon(spec).encode()).hexdigest()[:32]


def _canon(spec: dict) -> str:
    try:
        return json.dumps(spec, sort_keys=True, allow_nan=False, separators=(",", ":"))
    except (TypeError, ValueError) as e:
        raise TypeError(f"store spec must be JSON-ready finite values: {e}") from None


def _digest(index: np.ndarray, arrays: dict) -> str:
    """Content hash of one chunk: its indices and every per-cell array (dtype, shape and bytes)."""
    h = hashlib.sha256()
    for k, a in (("index", index), *sorted(arrays.items())):
        a = np.ascontiguousarray(a)
        h.update(f"{k}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _differences(old: dict, new: dict, prefix: str = "") -> list[str]:
    """Top-down names of the entries where two specs differ (for the refusal message)."""
    out = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k, "<absent>"), new.get(k, "<absent>")
        if isinstance(a, dict) and isinstance(b, dict):
            out += _differences(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append(f"{prefix}{k}")
    return out


def _describe(names: list[str]) -> str:
    if not names:
        return "the spec differs"
    shown = ", ".join(names[:6]) + (f" and {len(names) - 6} more" if len(names) > 6 else "")
    return f"{shown} differ{'s' if len(names) == 1 else ''}"


@contextlib.contextmanager
def _locked(path: Path):
    """An exclusive lock on ``path`` (a lock file) across processes; a no-op where flock is missing."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    with open(path, "a+") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


class _Store:
    """A chunk store at ``path`` for the results of ``spec`` (a JSON-ready dict: everything the per-cell
    values depend on) over ``n_cells`` cells.

    ``keys`` are the per-cell arrays (a cell's entry may itself be an array, e.g. its Floquet
    multipliers), ``dtypes`` those not float64; ``what`` names the computation in messages. Reports
    (rejected chunks, a rebuilt manifest) go to ``stream`` and are kept in ``self.reports``.
    """

    def __init__(self, path, spec: dict, n_cells: int, *, keys, dtypes=None, what: str = "sweep",
                 stream=sys.stderr):
        self.path = Path(path)
        if self.path.exists() and not self.path.is_dir():
            raise StoreError(f"{self.path}: exists and is not a folder (the {what}'s chunk store)")
        self.spec = {"what": what, "n_cells": int(n_cells), "keys": list(keys), **spec}
        self.key = spec_key(self.spec)
        self.n_cells, self.keys, self.what = int(n_cells), tuple(keys), what
        self.dtypes = dtypes or {}
        self.stream, self.reports = stream, []
        self._verified: dict[str, tuple] = {}  # file name -> (stat signature, index)
        self.path.mkdir(parents=True, exist_ok=True)
        with _locked(self.path / ".lock"):
            self._open_manifest()

    # -- manifest -------------------------------------------------------------------------------
    @property
    def manifest(self) -> Path:
        return self.path / "manifest.json"

    @property
    def journal(self) -> Path:
        return self.path / "hashes.jsonl"

    def _open_manifest(self):
        man = self.manifest
        if man.exists():
            try:
                old = json.loads(man.read_text())
                if not isinstance(old, dict):
                    raise ValueError("not a JSON object")
            except (ValueError, UnicodeDecodeError) as e:
                raise StoreError(f"{man}: unreadable store manifest ({e}); remove it to rebuild it from the "
                                 "chunks, or write elsewhere") from None
            if old.get("format") != FORMAT:
                raise StoreError(f"{self.path} is a chunk store of format {old.get('format', 1)} (without chunk "
                                 f"hashes), this mpajax writes format {FORMAT}: remove it or write elsewhere")
            if old.get("key") != self.key:
                diff = _describe(_differences(old.get("spec", {}), self.spec))
                raise StoreError(f"{self.path} holds a different {self.what} ({diff}): remove it or write "
                                 "elsewhere")
            return
        # No manifest: rebuild it from chunks of this spec, or refuse chunks of another one.
        foreign = []
        for f in sorted(self.path.glob("c*.npz")):
            try:
                with np.load(f, allow_pickle=False) as z:
                    k, s = str(z["_key"]), str(z["_spec"])
            except Exception:  # noqa: BLE001 - torn or not a chunk of this format: checked when read
                continue
            if k != self.key:
                foreign.append((f.name, s))
        if foreign:
            try:
                diff = _describe(_differences(json.loads(foreign[0][1]), self.spec))
            except ValueError:
                diff = "the spec differs"
            raise StoreError(f"{self.path} has no manifest.json and {len(foreign)} of its chunks (e.g. "
                             f"{foreign[0][0]}) belong to a different {self.what} ({diff}): remove it or write "
                             "elsewhere")
        if any(self.path.glob("c*.npz")):
            self._report(f"{man} was missing: rebuilt from the chunks that carry this {self.what}'s spec")
        with atomic_path(man) as tmp:
            Path(tmp).write_text(json.dumps({"format": FORMAT, "key": self.key, "spec": self.spec}, indent=1))

    def _recorded(self) -> dict[str, str]:
        """File name -> content hash from the journal (a torn last line, from a kill, is ignored)."""
        out = {}
        try:
            text = self.journal.read_text()
        except FileNotFoundError:
            return out
        for line in text.splitlines():
            try:
                rec = json.loads(line)
                out[str(rec["file"])] = str(rec["digest"])
            except (ValueError, KeyError, TypeError):
                continue
        return out

    def _report(self, msg: str):
        self.reports.append(msg)
        print(f"{self.what} store: {msg}", file=self.stream, flush=True)

    # -- chunks ---------------------------------------------------------------------------------
    def _check(self, f: Path, recorded: dict) -> tuple[np.ndarray | None, dict | None, str]:
        """(index, arrays, "") of a good chunk, or (None, None, why it is rejected)."""
        try:
            with np.load(f, allow_pickle=False) as z:
                names = set(z.files)
                missing = [k for k in ("index", *self.keys, *_META) if k not in names]
                if missing:
                    return None, None, f"lacks {', '.join(missing)} (not a chunk of this store's format)"
                key, digest = str(z["_key"]), str(z["_digest"])
                index = np.asarray(z["index"])
                arrays = {k: np.asarray(z[k]) for k in self.keys}
        except Exception as e:  # noqa: BLE001 - any unreadable file is a torn chunk
            return None, None, f"is torn or unreadable ({type(e).__name__})"
        if key != self.key:
            return None, None, f"belongs to a different {self.what} (its spec key differs)"
        if _digest(index, arrays) != digest:
            return None, None, "fails its content hash (altered after it was written)"
        if f.name in recorded and recorded[f.name] != digest:
            return None, None, "does not match the content hash recorded when it was written"
        if index.ndim != 1 or index.dtype.kind not in "iu" or index.size == 0 or \
                index.min() < 0 or index.max() >= self.n_cells or np.unique(index).size != index.size:
            return None, None, f"holds cell indices outside 0..{self.n_cells - 1} or repeated ones"
        if any(a.shape[:1] != index.shape for a in arrays.values()):
            return None, None, "holds arrays whose length differs from its index"
        return index, arrays, ""

    def _reject(self, f: Path, why: str):
        try:
            os.replace(f, f.with_name(f.name + ".rejected"))
        except FileNotFoundError:  # another process of the same run moved it first
            return
        self._report(f"chunk {f.name} {why}: renamed {f.name}.rejected, its cells are recomputed")

    def _chunks(self, load: bool):
        """(index, arrays or None) of every verified chunk; bad ones are reported and set aside."""
        recorded = self._recorded()
        for f in sorted(self.path.glob("c*.npz")):
            try:
                st = f.stat()
            except FileNotFoundError:
                continue
            sig = (st.st_mtime_ns, st.st_size, recorded.get(f.name))
            cached = self._verified.get(f.name)
            if cached is not None and cached[0] == sig and not load:
                yield cached[1], None
                continue
            index, arrays, why = self._check(f, recorded)
            if why:
                self._reject(f, why)
                continue
            self._verified[f.name] = (sig, index)
            yield index, arrays

    def done_mask(self) -> np.ndarray:
        done = np.zeros(self.n_cells, bool)
        for index, _ in self._chunks(load=False):
            done[index] = True
        return done

    def write(self, index: np.ndarray, out: dict):
        index = np.asarray(index, dtype=np.int64)
        arrays = {k: np.asarray(out[k]) for k in self.keys}
        digest = _digest(index, arrays)
        name = f"c{index[0]:09d}-{index[-1]:09d}.npz"
        # The rename and its journal line under one lock: two writers of one chunk (two runs of one spec) leave
        # the journal's last line for a file matching the file that won.
        with _locked(self.path / ".lock"):
            with atomic_path(self.path / name) as tmp, open(tmp, "wb") as fh:
                np.savez(fh, index=index, **arrays, _key=np.array(self.key), _spec=np.array(_canon(self.spec)),
                         _digest=np.array(digest))
            with open(self.journal, "a") as fh:
                fh.write(json.dumps({"file": name, "digest": digest}) + "\n")

    def gather(self) -> dict:
        """{key: (n_cells, ...)} from the verified chunks; refuses while a cell is missing."""
        res, done = {}, np.zeros(self.n_cells, bool)
        for index, arrays in self._chunks(load=True):
            for k in self.keys:
                if k not in res:  # a cell's trailing shape is the chunks'
                    res[k] = np.zeros((self.n_cells, *arrays[k].shape[1:]), self.dtypes.get(k, np.float64))
                res[k][index] = arrays[k]
            done[index] = True
        if not done.all():
            raise StoreError(f"{self.what} store {self.path}: {int((~done).sum())} of {self.n_cells} cells are "
                             "missing or were rejected: rerun to compute them")
        return {k: res[k] for k in self.keys}


class Progress:
    """The progress of a map over ``total`` cells (``done`` of them already in its store): after each finished
    batch, ``update(n)`` prints ``NAME: TAG done/total cells (x%), R cells/s, ETA H:MM:SS`` on ``stream`` (None:
    prints nothing).

    The rate is an exponential moving average (weight ``alpha`` per batch) of the batches' seconds per cell,
    so one slow or fast batch moves the ETA a little, not all the way; the first batch, which also compiles,
    counts only until a second one is in. With ``budget_s``, the first rate measured without the compile (the
    second batch) is checked once: a run that it puts more than ``BUDGET_SLACK`` over the budget stops there
    with a LimitError that gives the estimate (its finished batches are in ``store``, a rerun resumes).
    ``clock`` (seconds) is for tests."""

    BUDGET_SLACK = 1.25  # a rate measured on two batches is noisy: a run just over the budget goes on

    def __init__(self, total: int, done: int = 0, *, stream=None, name: str = "sweep", tag: str = "",
                 budget_s: float | None = None, store=None, alpha: float = 0.3, clock=time.perf_counter):
        self.total, self.done, self.stream, self.name, self.tag = int(total), int(done), stream, name, tag
        self.budget_s, self.store, self.alpha, self.clock = budget_s, store, alpha, clock
        self.t0 = self._last = clock()
        self.batches, self.sec_per_cell = 0, None

    @property
    def rate(self) -> float:
        """Cells per second, smoothed (0 before the first batch)."""
        return 1.0 / self.sec_per_cell if self.sec_per_cell else 0.0

    def eta(self) -> float:
        return (self.total - self.done) * self.sec_per_cell if self.sec_per_cell else math.inf

    def update(self, n: int) -> None:
        now = self.clock()
        per_cell = (now - self._last) / max(int(n), 1)
        self._last, self.done, self.batches = now, self.done + int(n), self.batches + 1
        if self.batches <= 2:  # the second batch replaces the first, which carried the compile
            self.sec_per_cell = per_cell
        else:
            self.sec_per_cell = self.alpha * per_cell + (1 - self.alpha) * self.sec_per_cell
        if self.stream is not None:
            share = 100 * self.done / max(self.total, 1)
            print(f"{self.name}: {self.tag}{self.done}/{self.total} cells ({share:.1f}%), {self.rate:.3g} cells/s, "
                  f"ETA {clock_time(self.eta())}", file=self.stream, flush=True)
        if self.budget_s is not None and self.batches == 2:
            self._check_budget(now)

    def _check_budget(self, now: float) -> None:
        from ._limits import LimitError, hours

        spent = now - self.t0
        total_s = spent + self.eta()
        if total_s > self.BUDGET_SLACK * self.budget_s:
            where = f" in {self.store}" if self.store else ""
            raise LimitError(f"{self.name}: stopped after {self.done:,} of {self.total:,} cells: at the measured "
                             f"{self.rate:.3g} cells/s it would take about {hours(total_s)}, more than --max-hours "
                             f"{self.budget_s / 3600:.3g}; the finished cells are kept{where}: rerun with --max-hours "
                             f"{math.ceil(total_s / 3600 * 1.2)} to resume and allow it")


def clock_time(seconds: float) -> str:
    """H:MM:SS (hours not wrapped at a day), or "?" for an unknown time."""
    if not math.isfinite(seconds):
        return "?"
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


def map_rows(grid_fn, omega, sigma, fields, *, dtypes=None, chunks: int = 8, store=None, spec: dict | None = None,
             what: str = "map", tag: str = "map", stream=sys.stderr) -> dict:
    """``grid_fn(omega_block, sigma)`` over all of ``omega`` in ``chunks`` equal row blocks (one compile; the
    last block padded), with the sweep's progress line (cells done, smoothed rate, ETA: :class:`Progress`) after
    each block.

    ``grid_fn`` returns an object whose attributes ``fields`` are shaped (rows, len(sigma), ...) (e.g.
    ``stability_grid``, ``lyapunov_grid``). With ``store`` (a folder), each finished block goes at once into
    a chunk store keyed by ``spec`` (what the results depend on), and a rerun loads the blocks found there:
    a killed run loses at most the block in flight. Returns {field: (len(omega), len(sigma), ...) array}.
    """
    omega, sigma = np.asarray(omega, float), np.asarray(sigma, float)
    n_om, n_sg = omega.size, sigma.size
    dtypes = {} if dtypes is None else dtypes
    rows = max(1, math.ceil(n_om / max(1, min(chunks, n_om))))
    full = {**(spec or {}), "omega": omega.tolist(), "sigma": sigma.tolist(), "rows": rows}
    st = None if store is None else _Store(store, full, n_om * n_sg, keys=fields, dtypes=dtypes, what=what,
                                           stream=stream)
    done_cells = np.zeros(n_om * n_sg, bool) if st is None else st.done_mask()
    parts, total = {}, n_om * n_sg
    progress = Progress(total, int(done_cells.sum()), stream=stream, name=tag)
    for start in range(0, n_om, rows):
        om = omega[start:start + rows]
        index = np.arange(start * n_sg, (start + om.size) * n_sg)
        if done_cells[index].all():
            continue
        pad = np.concatenate([om, np.full(rows - om.size, om[-1])])  # same shape: no recompile
        r = jax.device_get(grid_fn(pad, sigma))
        out = {k: np.asarray(getattr(r, k))[:om.size].astype(dtypes.get(k, np.float64)) for k in fields}
        if st is None:
            parts[start] = out
        else:  # kept on disk only: gathered from the store at the end
            st.write(index, {k: v.reshape(index.size, *v.shape[2:]) for k, v in out.items()})
        progress.update(index.size)
    if st is not None:
        return {k: v.reshape(n_om, n_sg, *v.shape[1:]) for k, v in st.gather().items()}
    return {k: np.concatenate([parts[s][k] for s in sorted(parts)], 0) for k in fields}

