"""Parquet parts, manifest, resume and merge of a Monte-Carlo output directory.

Layout: ``DIR/parts/proc-PPPP-of-QQQQ/chunk-<start>-<stop>.parquet`` plus a
``manifest.jsonl`` per process.  A chunk file is written to a temporary name, fsynced and
renamed (atomic on POSIX), *then* a manifest line is appended: a chunk counts as complete
only when its manifest line exists and the file has the recorded row count.  Files without a
manifest line (a kill between rename and append) and temporaries are never read; their runs
are recomputed on ``--resume``.  ``merge_parts`` checks that runs ``0..n-1`` are each present
exactly once.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

PARTS = "parts"
MANIFEST = "manifest.jsonl"


class Chunk(NamedTuple):
    start: int
    stop: int
    path: Path
    rows: int


def part_dir(out: Path, process: int, count: int) -> Path:
    return Path(out) / PARTS / f"proc-{process:04d}-of-{count:04d}"


def write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as handle:
        handle.write(data)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(tmp, path)


def write_chunk(directory: Path, columns: dict[str, np.ndarray]) -> Chunk:
    """Write one chunk's rows (contiguous run indices) atomically and record it."""
    directory.mkdir(parents=True, exist_ok=True)
    index = columns["run_index"]
    start, stop = int(index[0]), int(index[-1]) + 1
    if not np.array_equal(index, np.arange(start, stop)):
        raise RuntimeError("a chunk must hold contiguous run indices")
    path = directory / f"chunk-{start:010d}-{stop:010d}.parquet"
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    pq.write_table(pa.table(columns), tmp)
    with open(tmp, "rb+") as handle:
        os.fsync(handle.fileno())
    os.replace(tmp, path)
    line = json.dumps({"start": start, "stop": stop, "file": path.name, "rows": stop - start})
    with open(directory / MANIFEST, "a") as handle:
        handle.write(line + "\n")
        handle.flush()
        os.fsync(handle.fileno())
    return Chunk(start, stop, path, stop - start)


def completed_chunks(out: Path) -> list[Chunk]:
    """Chunks recorded in every process's manifest whose files are intact (sorted)."""
    found = []
    for manifest in sorted((Path(out) / PARTS).glob(f"*/{MANIFEST}")):
        for line in manifest.read_text().splitlines():
            try:
                entry = json.loads(line)
            except json.JSONDecodeError:
                continue  # a torn last line: that chunk is not complete
            path = manifest.parent / entry["file"]
            if path.exists() and pq.ParquetFile(path).metadata.num_rows == entry["rows"]:
                found.append(Chunk(entry["start"], entry["stop"], path, entry["rows"]))
    return sorted(set(found))


def done_mask(n: int, chunks: list[Chunk]) -> np.ndarray:
    mask = np.zeros(n, bool)
    for c in chunks:
        mask[c.start:min(c.stop, n)] = True
    return mask


def process_slice(n: int, process: int, count: int) -> tuple[int, int]:
    """Contiguous slice ``[start, stop)`` of the index space for process ``process``."""
    if not 0 <= process < count:
        raise ValueError(f"process index {process} outside [0, {count})")
    return n * process // count, n * (process + 1) // count


def pending_runs(n: int, process: int, count: int, chunks: list[Chunk]) -> np.ndarray:
    start, stop = process_slice(n, process, count)
    mask = done_mask(n, chunks)[start:stop]
    return np.arange(start, stop)[~mask]


def contiguous_runs(indices: np.ndarray, size: int):
    """Split sorted indices into chunks of at most ``size`` contiguous indices."""
    if len(indices) == 0:
        return
    breaks = np.flatnonzero(np.diff(indices) != 1) + 1
    for block in np.split(indices, breaks):
        for start in range(0, len(block), size):
            yield block[start:start + size]


def merge_parts(out: Path, n: int) -> pa.Table:
    """All rows ``0..n-1`` sorted by run index; raises if a run is missing or duplicated."""
    chunks = completed_chunks(out)
    counts = np.zeros(n, np.int64)
    for c in chunks:
        if c.stop > n:
            raise ValueError(f"chunk {c.path} holds runs up to {c.stop - 1} >= n = {n}")
        counts[c.start:c.stop] += 1
    if np.any(counts > 1):
        dup = np.flatnonzero(counts > 1)
        raise ValueError(f"{dup.size} run(s) written more than once, e.g. {dup[:5].tolist()}")
    if np.any(counts == 0):
        missing = np.flatnonzero(counts == 0)
        raise ValueError(f"{missing.size} run(s) missing, e.g. {missing[:5].tolist()}: "
                         "finish them with --resume")
    table = pa.concat_tables([pq.read_table(c.path) for c in chunks]).sort_by("run_index")
    index = table.column("run_index").to_numpy()
    if not np.array_equal(index, np.arange(n)):
        raise ValueError("merged run_index is not 0..n-1: the parts are inconsistent")
    return table


def write_table_atomic(table: pa.Table, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    pq.write_table(table, tmp)
    os.replace(tmp, path)


def json_safe(obj):
    """Strict JSON: non-finite floats as the strings "inf", "-inf", "nan"."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, float) and not np.isfinite(obj):
        return str(obj)
    return obj


def write_json_atomic(obj, path: Path) -> None:
    text = json.dumps(json_safe(obj), indent=2, default=str, allow_nan=False)
    write_atomic(Path(path), (text + "\n").encode())
