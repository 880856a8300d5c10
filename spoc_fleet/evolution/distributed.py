"""Where evaluations run: in this process, a local process pool, or a Dask cluster (`tcp://HOST:8786`).

Requests are grouped by (backend, mission) so every chunk is one vectorised batch-simulator call;
each chunk's results are handed back as soon as it finishes, so the archive stores them at once.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Callable, Sequence

import numpy as np

from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.lifecycle import die_with_parent


def evaluate_chunk(backend: str, mission, genomes, seeds) -> tuple[np.ndarray, ...]:
    """One vectorised call of the evaluator: (aggregation, motion, cohesion, collided, success, score) per run."""
    from spoc_fleet.evaluation import evaluate_runs

    agg, mot, coh, col, ok, score, _, _ = evaluate_runs(list(genomes), list(seeds), mission, backend=backend,
                                                        workers=1)
    return (np.asarray(agg), np.asarray(mot), np.asarray(coh), np.asarray(col, bool), np.asarray(ok, bool),
            np.asarray(score, float))


class Evaluator:
    """Evaluate run requests (objects with .backend, .mission, .genome, .seed) in chunks.

    workers = 0: one process per core; 1: in this process. scheduler: a Dask scheduler address.
    """

    def __init__(self, workers: int = 0, scheduler: str | None = None, max_chunk: int = 64):
        if workers < 0:
            raise SpocInputError("--workers", f"must be >= 0 (got {workers})")
        self.workers = workers or os.cpu_count() or 1
        self.scheduler = scheduler
        self.max_chunk = max_chunk
        self._pool = None
        self._client = None

    def __enter__(self) -> "Evaluator":
        if self.scheduler:
            self._client = connect_dask(self.scheduler)
            self.workers = max(1, sum(self._client.nthreads().values()))
        elif self.workers > 1:
            self._pool = ProcessPoolExecutor(max_workers=self.workers, initializer=die_with_parent,
                                             initargs=(os.getpid(),))
        return self

    def __exit__(self, *exc) -> bool:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
        if self._client is not None:
            self._client.close()
        return False

    @property
    def where(self) -> str:
        if self._client is not None:
            return f"Dask {self.scheduler} ({self.workers} threads)"
        return f"local, {self.workers} process{'es' if self.workers > 1 else ''}"

    def chunks(self, requests: Sequence) -> list[list]:
        groups: dict[tuple, list] = {}
        keys: dict[int, str] = {}  # same mission content = same batch, whichever experiment asks
        for r in requests:
            if id(r.mission) not in keys:  # serialise each mission object once, not once per request
                keys[id(r.mission)] = r.mission.model_dump_json()
            mk = keys[id(r.mission)]
            groups.setdefault((r.backend, mk), []).append(r)
        size = min(max(math.ceil(len(requests) / (2 * self.workers)), 8), self.max_chunk)
        out = []
        for reqs in groups.values():
            pieces = max(1, math.ceil(len(reqs) / size))
            bounds = np.linspace(0, len(reqs), pieces + 1).astype(int)
            out += [reqs[a:b] for a, b in zip(bounds[:-1], bounds[1:]) if b > a]
        return out

    def evaluate(self, requests: Sequence, on_chunk: Callable[[list, tuple], None]) -> None:
        """Evaluate all requests; call on_chunk(requests_of_chunk, (agg, motion, cohesion, collided, success))."""
        chunks = self.chunks(requests)

        def args(ch):
            return ch[0].backend, ch[0].mission, [r.genome for r in ch], [r.seed for r in ch]

        if self._client is not None:
            from distributed import as_completed as dask_completed

            futs = {self._client.submit(evaluate_chunk, *args(ch), pure=False): ch for ch in chunks}
            for fut in dask_completed(list(futs)):
                on_chunk(futs[fut], fut.result())
        elif self._pool is not None and len(chunks) > 1:
            futs = {self._pool.submit(evaluate_chunk, *args(ch)): ch for ch in chunks}
            for fut in as_completed(futs):
                on_chunk(futs[fut], fut.result())
        else:
            for ch in chunks:
                on_chunk(ch, evaluate_chunk(*args(ch)))


def connect_dask(address: str):
    """A Dask client for `tcp://HOST:PORT`; a clear error when nothing answers there."""
    if not address.startswith(("tcp://", "tls://", "inproc://", "ws://", "wss://")):
        raise SpocInputError("--scheduler", f"must be a Dask address like tcp://HOST:8786 (got {address!r})")
    try:
        from distributed import Client
    except ImportError:  # pragma: no cover - dask[distributed] is a dependency
        raise SpocInputError("--scheduler", "dask.distributed is not installed") from None
    try:
        return Client(address, timeout="10s")
    except (OSError, TimeoutError) as exc:
        raise SpocInputError("--scheduler", f"no Dask scheduler answers at {address} ({exc})") from None
