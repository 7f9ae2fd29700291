"""``qafttc-mav campaign``: run a campaign's tasks on an engine, journal them, resume.

Work in ``--out DIR``:

- ``campaign.json``: the campaign as normalised when it started. Running again with the same
  DIR continues where it stopped; a different campaign file there is an error naming what
  changed.
- ``twins/<key>.npz``: each fault-free twin, flown once per (controller, delta A, seed) and
  shared by every case with that key (written atomically).
- ``rows.jsonl``: one line per (case, controller), appended and flushed as each case finishes,
  so Ctrl-C or a killed worker loses at most the cases in flight. A torn last line is ignored.
- at the end: ``results.parquet`` (rows sorted by case and controller, fixed columns: the same
  table value for value whatever the engine and the worker count), ``summary.json``, plots.

Engines: ``local`` (a process pool, ``--workers`` default the number of cores) and ``ray``
(a local ``ray.init()`` or ``--ray-address`` for a cluster; ``pip install -e '.[ray]'``).
Twins go first (their tasks do not depend on anything), then the cases, each given its twin.
A fault-free case (loe 0) is its own twin: no twin is flown for it.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np

from ..errors import ConfigError, QafttcError
from .flights import COLUMNS, ResultKind, Task, TaskResult, error_row, run_task, stop_worker
from .spec import UNCERTAINTY_AXES, Campaign, load_campaign, resolve_campaign_path, spec_changes

log = logging.getLogger(__name__)


class CampaignError(QafttcError):
    """The campaign cannot run as asked (changed file in DIR, engine missing)."""


def twin_name(key: str) -> str:
    return key.replace(":", "_").replace("'", "").replace(" ", "")


def check_out_dir(out: Path, campaign: Campaign) -> bool:
    """``--out``: a missing or empty directory (a new campaign; False) or one that holds this
    campaign's own journal (continued; True). Anything else -- a file, a directory with other
    files, another campaign's journal -- is a CampaignError, and nothing in it is touched."""
    if not out.exists():
        return False
    if not out.is_dir():
        raise CampaignError(f"--out {out}: not a directory")
    spec_file = out / "campaign.json"
    if not spec_file.is_file():
        if any(out.iterdir()):
            raise CampaignError(f"--out {out}: the directory holds files that are not a campaign "
                                "journal (use a new or empty directory)")
        return False
    try:
        old = json.loads(spec_file.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CampaignError(f"--out {out}: campaign.json is not a campaign journal ({exc})") from exc
    if not isinstance(old, dict):
        raise CampaignError(f"--out {out}: campaign.json is not a campaign journal")
    changes = spec_changes(old, campaign.spec)
    if changes:
        more = f"; and {len(changes) - 2} more" if len(changes) > 2 else ""
        raise CampaignError(f"{out} holds another campaign; changed: {'; '.join(changes[:2])}"
                            f"{more} (use a new --out, or restore the file)")
    return True


class Journal:
    def __init__(self, out: Path, campaign: Campaign):
        self.out = out
        resumed = check_out_dir(out, campaign)
        out.mkdir(parents=True, exist_ok=True)
        (out / "twins").mkdir(exist_ok=True)
        if not resumed:
            (out / "campaign.json").write_text(json.dumps(campaign.spec, indent=1) + "\n")
        self.rows: dict[str, dict] = {}
        path = out / "rows.jsonl"
        if path.exists():
            for line in path.read_text().splitlines():
                try:
                    row = json.loads(line)
                except json.JSONDecodeError:
                    continue                       # a line torn by a kill
                if isinstance(row, dict) and "case_id" in row and "controller" in row:
                    self.rows[f"{row['case_id']}:{row['controller']}"] = row
        self._fh = open(path, "a")

    def twin_path(self, key: str) -> Path:
        return self.out / "twins" / f"{twin_name(key)}.npz"

    def has_twin(self, key: str) -> bool:
        return self.twin_path(key).exists()

    def save_twin(self, key: str, arrays: dict) -> None:
        p = self.twin_path(key)
        tmp = p.with_name(p.name + ".tmp.npz")
        np.savez(tmp, **arrays)
        os.replace(tmp, p)

    def load_twin(self, key: str) -> dict:
        with np.load(self.twin_path(key)) as z:
            return {k: z[k] for k in z.files}

    def add(self, key: str, row: dict) -> None:
        self.rows[key] = row
        self._fh.write(json.dumps(row, allow_nan=False) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        self._fh.close()


class Progress:
    def __init__(self, total: int, done: int, stream=sys.stderr):
        self.total, self.done0, self.done = total, done, done
        self.t0 = time.monotonic()
        self.stream = stream
        self._last = 0.0
        # a terminal gets a bar redrawn in place; a log file or pipe a line every 10 s
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self._every = 0.2 if self.tty else 10.0

    def step(self, n: int = 1) -> None:
        self.done += n
        now = time.monotonic()
        if now - self._last < self._every and self.done < self.total:
            return
        self._last = now
        rate = (self.done - self.done0) / max(now - self.t0, 1e-9)
        left = (self.total - self.done) / rate if rate > 0 else float("inf")
        eta = f"{int(left // 60)}m{int(left % 60):02d}s" if np.isfinite(left) else "--"
        width = 30
        fill = int(width * self.done / max(self.total, 1))
        print(f"{chr(13) if self.tty else ''}  [{'#' * fill}{'.' * (width - fill)}] {self.done}/"
              f"{self.total} flights {rate * 60:.0f}/min ETA {eta}   ", end="" if self.tty else "\n",
              file=self.stream, flush=True)

    def finish(self) -> None:
        if self.tty:
            print("", file=self.stream, flush=True)


# ------------------------------------------------------------------ engines
def _worker_init() -> None:
    """A pool worker's signals: Ctrl-C reaches the whole foreground process group and is the
    parent's to handle (it stops the workers); SIGTERM, the parent stopping it, ends the worker
    at once, its lockstep processes stopped first. (Inherited, the parent's handler made a
    KeyboardInterrupt that the pool returned as the task's result, and the worker, SIGTERM now
    ignored, flew on through its queue after the campaign had exited.)"""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _worker_stop)


def _worker_stop(signum, frame) -> None:
    stop_worker()
    os._exit(128 + signum)


class LocalEngine:
    """A process pool. A worker that dies (a crash, the OOM killer) breaks the pool and every
    task in flight with it: those are flown again one by one, each in a fresh single-worker
    pool, so only the task that kills its worker again is recorded as an error."""

    def __init__(self, workers: int):
        self.workers = workers
        self.pool = None
        self._size = workers

    def _run(self, items, workers):
        """Yield (task, result) as they finish; return the tasks lost to a broken pool. The
        pool lives on between calls (its workers keep their state: the mavlink transport's
        processes) unless it broke or had another size."""
        if self.pool is not None and self._size != workers:
            self.pool.shutdown(wait=True)
            self.pool = None
        if self.pool is None:
            self.pool, self._size = ProcessPoolExecutor(workers, initializer=_worker_init), workers
        pool = self.pool
        futs = {pool.submit(run_task, t, tw): (t, tw) for t, tw in items}
        lost = []
        pending = set(futs)
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                try:
                    res = f.result()
                except BrokenProcessPool:
                    lost.append(futs[f])
                    continue
                yield futs[f][0], res
        if lost:
            pool.shutdown(wait=False, cancel_futures=True)
            self.pool = None
        return lost

    def map(self, items):
        """items: list of (task, twin arrays or None); yields (task, result) as they finish."""
        lost = yield from self._run(list(items), self.workers)
        if lost:
            log.warning("a worker died: %d tasks in flight are flown again one by one", len(lost))
        for item in lost:
            again = yield from self._run([item], 1)
            if again:
                yield item[0], _died(item[0])

    def close(self, cancel: bool = False) -> None:
        """Shut the pool down; with ``cancel`` (an interrupt) its workers are stopped at once
        instead of finishing the flights they hold."""
        if self.pool is None:
            return
        procs = list((getattr(self.pool, "_processes", None) or {}).values()) if cancel else []
        self.pool.shutdown(wait=not cancel, cancel_futures=cancel)
        for p in procs:
            if p.is_alive():
                p.terminate()
        for p in procs:
            p.join(2.0)
        self.pool = None


def _failed(t: Task, why) -> TaskResult:
    """The result of a task that did not return one (``why``: text or exception)."""
    if t.case is None:
        return TaskResult(ResultKind.TWIN_ERROR, t.key, str(why))
    return TaskResult(ResultKind.ROW, t.key, error_row(t.case, t.controller, why))


def _died(t: Task) -> TaskResult:
    return _failed(t, "worker process died during the flight (also when flown alone)")


class RayEngine:
    def __init__(self, workers: int, address: str | None):
        try:
            import ray
        except ImportError as exc:
            raise CampaignError("--engine ray needs Ray: pip install -e '.[ray]'") from exc
        self.ray = ray
        if not ray.is_initialized():
            if address:
                ray.init(address=address, log_to_driver=False)
            else:
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        self.remote = ray.remote(run_task)

    def map(self, items):
        refs = {self.remote.remote(t, tw): t for t, tw in items}
        pending = list(refs)
        while pending:
            done, pending = self.ray.wait(pending, num_returns=1)
            for r in done:
                t = refs[r]
                try:
                    yield t, self.ray.get(r)
                except Exception as exc:  # noqa: BLE001 - a dead worker: record it
                    yield t, _died(t) if "died" in str(exc).lower() else _failed(t, exc)

    def close(self, cancel: bool = False) -> None:
        pass


# ------------------------------------------------------------------ the run
def run_campaign(campaign_path: str | Path, out: str | Path, workers: int | None = None,
                 engine: str = "local", ray_address: str | None = None, limit: int | None = None,
                 transport: str = "inprocess", stream=sys.stderr,
                 campaign: Campaign | None = None) -> dict:
    """Fly the campaign of ``campaign_path`` (``campaign``: the same file, already loaded) into
    ``out``; returns the summary."""
    campaign_path = str(resolve_campaign_path(campaign_path).resolve())
    if campaign is None:
        campaign = load_campaign(campaign_path)
    if transport not in ("inprocess", "mavlink"):
        raise CampaignError(f"--transport must be inprocess or mavlink, got {transport!r}")
    varied = [k for k in UNCERTAINTY_AXES if k in campaign.spec["axes"]]
    if transport == "mavlink" and varied:
        raise CampaignError(f"--transport mavlink varies only delta_a and plant from flight to "
                            f"flight, not {', '.join(varied)}: fly this campaign in process")
    out = Path(out)
    journal = Journal(out, campaign)
    cases = campaign.cases[:limit] if limit else campaign.cases
    workers = workers or os.cpu_count() or 1
    eng = LocalEngine(workers) if engine == "local" else RayEngine(workers, ray_address)
    tasks = [Task(campaign_path, c, k, c.twin_key(), transport) for c in cases
             for k in campaign.controllers]
    todo = [t for t in tasks if t.key not in journal.rows]
    twin_keys = sorted({(t.controller, t.twin_key) for t in todo if t.case.faulted})
    twin_tasks = [Task(campaign_path, None, k, tk, transport) for k, tk in twin_keys]
    twin_todo = [t for t in twin_tasks if not journal.has_twin(t.key)]
    total = len(tasks) + len(twin_tasks)
    prog = Progress(total, total - len(todo) - len(twin_todo), stream)
    print(f"campaign {campaign.name}: {len(cases)} cases x {len(campaign.controllers)} "
          f"controllers = {len(tasks)} flights + {len(twin_tasks)} shared fault-free twins; "
          f"{len(todo) + len(twin_todo)} to fly on {engine} with {workers} workers",
          file=stream, flush=True)
    t0 = time.monotonic()
    twin_errors = {}
    flown = 0
    try:
        for t, (kind, key, payload) in eng.map([(t, None) for t in twin_todo]):
            if kind == ResultKind.TWIN:
                journal.save_twin(key, payload)
            else:
                twin_errors[key] = payload
            flown += 1
            prog.step()
        items, twins = [], {}           # each twin read once (cases share a few twins)
        for t in todo:
            if not t.case.faulted:
                items.append((t, None))         # its own twin (flights.run_task)
                continue
            tkey = Task(campaign_path, None, t.controller, t.twin_key, transport).key
            if tkey not in twins:
                twins[tkey] = journal.load_twin(tkey) if journal.has_twin(tkey) else None
            items.append((t, twins[tkey]))
        for t, (kind, key, row) in eng.map(items):
            journal.add(key, row)
            flown += 1
            prog.step()
    except KeyboardInterrupt:
        prog.finish()
        eng.close(cancel=True)
        journal.close()
        print(f"interrupted: {len(journal.rows)} of {len(tasks)} flights kept in {out}; run the "
              f"same command again to continue", file=stream)
        raise
    prog.finish()
    eng.close()
    journal.close()
    wall = time.monotonic() - t0
    for key, err in twin_errors.items():
        log.warning("twin %s failed: %s", key, err.splitlines()[0])
    from .results import write_results
    rows = [journal.rows[t.key] for t in tasks if t.key in journal.rows]
    summary = write_results(out, campaign, rows, {"flights_flown": flown, "wall_s": wall,
                                                  "engine": engine, "workers": workers,
                                                  "transport": transport})
    return summary


__all__ = ["run_campaign", "CampaignError", "ConfigError", "COLUMNS"]
