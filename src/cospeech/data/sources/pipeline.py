"""Parallel, resumable, never-partial conversion of source items into a corpus.

A source adapter lists its items as :class:`Unit` objects (one BVH take,
one lmdb video, ...) and gives a picklable ``convert(unit) -> [clip, ...]``
where each clip is a dict of :meth:`cospeech.data.corpus_writer.CorpusWriter.add`
keyword arguments.  :func:`run_prepare` then

* skips units already in the corpus (clip meta ``source`` and
  ``source_key``), so a second run only does what is left;
* converts the rest in worker processes (forked; results consumed in
  submission order, so the corpus order does not depend on timing), with
  a progress bar;
* catches every failure of a unit — a :class:`~cospeech.errors.UserError`
  gives its message, anything else its type and message — and reports it,
  skipping the unit; the run goes on.  A unit whose worker process dies
  (e.g. out of memory) is found by rerunning the unfinished units one at
  a time, and failed (a later run retries it);
* checks each clip as the corpus writer would *before* adding it, so a
  unit goes in whole or not at all;
* commits the corpus every ``commit_seconds`` and at the end, each commit
  atomic (:class:`~cospeech.data.corpus_writer.CorpusWriter`): an interrupted run
  keeps every committed batch and nothing half-written.  Ctrl-C commits
  the finished units first.

Warnings raised while converting a unit (e.g. a BVH ``Frames:`` count that
disagrees with the data, an audio/motion length mismatch) are stored in
the clip meta (``warnings``) and listed in the report.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import time
import warnings
from collections import deque
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ... import FPS, SAMPLE_RATE, __version__
from ...errors import UserError
from ...io import validate_dirvec
from ..corpus import Corpus
from ..corpus_format import INDEX, CorpusError, check_entry
from ..corpus_writer import CorpusWriter

DIED = "its worker process died (out of memory or a crash) while converting it; rerun to retry"


@dataclass(frozen=True)
class Unit:
    """One source item: ``key`` is unique within the source (the resume key)."""

    key: str
    payload: tuple = ()


@dataclass
class Outcome:
    """What converting one unit gave: clips (CorpusWriter.add kwargs) or an error."""

    key: str
    clips: list = field(default_factory=list)
    warnings: list = field(default_factory=list)
    error: str | None = None


@dataclass
class PrepareReport:
    """Counts and problems of one ``prepare`` run (see :meth:`summary`)."""

    source: str
    out: str
    found: int = 0
    filtered: int = 0
    skipped_done: int = 0
    converted: int = 0
    clips: int = 0
    seconds: float = 0.0
    batches: int = 0
    elapsed: float = 0.0
    failed: list = field(default_factory=list)     # (key, reason)
    warnings: list = field(default_factory=list)   # (key, message)

    @property
    def ok(self) -> bool:
        return not self.failed

    def to_json(self) -> dict:
        d = {k: getattr(self, k) for k in ("source", "out", "found", "filtered", "skipped_done",
                                           "converted", "clips", "seconds", "batches", "elapsed")}
        d["failed"] = [{"item": k, "reason": r} for k, r in self.failed]
        d["warnings"] = [{"item": k, "message": m} for k, m in self.warnings]
        return d

    def summary(self, max_lines: int = 50) -> str:
        """Human-readable summary: counts, then every failure and warning (capped)."""
        rate = self.converted / self.elapsed if self.elapsed > 0 else 0.0
        lines = [f"prepare {self.source} -> {self.out}",
                 f"  {self.found} item(s) found" + (f" ({self.filtered} filtered out)" if self.filtered else ""),
                 f"  {self.skipped_done} already in the corpus (skipped)",
                 f"  {self.converted} converted: {self.clips} clip(s), {self.seconds / 60:.1f} min, "
                 f"{self.batches} commit(s), {self.elapsed:.1f} s ({rate:.2f} items/s)",
                 f"  {len(self.failed)} failed"]
        for title, rows in (("failed", self.failed), ("warnings", self.warnings)):
            if rows:
                lines.append(f"\n{title}:")
                lines += [f"  {k}: {r}" for k, r in rows[:max_lines]]
                if len(rows) > max_lines:
                    lines.append(f"  ... and {len(rows) - max_lines} more (see --report)")
        return "\n".join(lines)


def default_workers() -> int:
    """Worker processes by default: the CPUs available to this process, at most 8."""
    return max(1, min(len(os.sched_getaffinity(0)), 8))


# ----------------------------------------------------------------------------
# Running
# ----------------------------------------------------------------------------

def check_clip(c: dict) -> None:
    """Raise :class:`UserError` if :meth:`CorpusWriter.add` would refuse this clip."""
    dv = validate_dirvec(c["dirvec"], what="converted motion")
    au = np.asarray(c["audio"])
    if au.ndim != 1 or not np.issubdtype(au.dtype, np.floating) or not np.all(np.isfinite(au)):
        raise UserError(f"converted audio must be finite 1-D float, got {au.shape} {au.dtype}")
    entry = {"id": c.get("id") or "x", "speaker": c["speaker"], "domain": c["domain"],
             "split": c["split"], "n_frames": len(dv), "n_samples": len(au), "fps": FPS,
             "sr": SAMPLE_RATE}
    try:
        check_entry(entry)
        json.dumps(c.get("meta", {}), allow_nan=False)
    except (CorpusError, TypeError, ValueError) as e:
        raise UserError(str(e)) from None


def convert_unit(convert, unit: Unit) -> Outcome:
    """Run ``convert(unit)`` with every failure and warning captured (runs in a worker)."""
    out = Outcome(unit.key)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            clips = list(convert(unit))
            if not clips:
                raise UserError("no clips converted")
            for c in clips:
                check_clip(c)
            out.clips = clips
        except UserError as e:
            out.error = str(e)
        except Exception as e:  # a bug or an unforeseen file problem: report, do not stop the run
            out.error = f"{type(e).__name__}: {e}"
    out.warnings = list(dict.fromkeys(str(w.message) for w in caught))
    return out


def _outcomes(convert, units: list[Unit], workers: int):
    """An iterator over the :class:`Outcome` of every unit, in order.

    With several workers the pool is started (and its first units
    submitted) before this returns, i.e. before the caller starts any
    thread of its own (the progress bar): workers are forked from a
    single-threaded parent.  If a worker dies, the pool is rebuilt and the
    units that had not finished are rerun one at a time in a fresh
    process, so exactly the unit that kills its process is failed.
    """
    if workers <= 1:
        return (convert_unit(convert, u) for u in units)
    ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
    todo = iter(units)
    inflight: deque = deque()
    pool = [ProcessPoolExecutor(workers, mp_context=ctx)]

    def isolated(u: Unit) -> Future:
        done: Future = Future()
        with ProcessPoolExecutor(1, mp_context=ctx) as one:
            try:
                done.set_result(one.submit(convert_unit, convert, u).result())
            except BrokenProcessPool:
                done.set_result(Outcome(u.key, error=DIED))
        return done

    def recover():
        pool[0].shutdown(wait=False, cancel_futures=True)
        for i, (u, f) in enumerate(inflight):
            if not (f.done() and not f.cancelled() and f.exception() is None):
                inflight[i] = (u, isolated(u))
        pool[0] = ProcessPoolExecutor(workers, mp_context=ctx)

    def fill():
        while len(inflight) < 2 * workers:
            u = next(todo, None)
            if u is None:
                return
            try:
                fut = pool[0].submit(convert_unit, convert, u)
            except BrokenProcessPool:
                recover()
                fut = pool[0].submit(convert_unit, convert, u)
            inflight.append((u, fut))

    def run():
        try:
            while inflight:
                try:
                    res = inflight[0][1].result()
                except BrokenProcessPool:
                    recover()
                    continue
                inflight.popleft()
                fill()
                yield res
        finally:
            pool[0].shutdown(wait=True, cancel_futures=True)

    fill()
    return run()


def existing_keys(out: Path, source: str) -> tuple[set[str], dict]:
    """Resume keys of ``source`` already in the corpus at ``out``, and its meta."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UserError(f"{out} exists and is not a directory")
    if not (out / INDEX).exists():
        if out.is_dir() and any(out.iterdir()):
            raise UserError(f"{out} is a non-empty directory without a corpus; choose a new "
                            "directory or an existing corpus")
        return set(), {}
    corpus = Corpus(out)
    keys = {e["meta"].get("source_key") for e in corpus.entries
            if e.get("meta", {}).get("source") == source}
    return {k for k in keys if k}, dict(corpus.meta)


def run_prepare(source: str, units: list[Unit], convert, out, *, workers: int | None = None,
                progress: bool = True, source_meta: dict | None = None, filtered: int = 0,
                commit_seconds: float = 60.0) -> PrepareReport:
    """Convert ``units`` with ``convert`` into the corpus at ``out`` (created or appended).

    ``source_meta`` is stored under the corpus meta ``sources[source]``;
    ``filtered`` is only reported.  Returns a :class:`PrepareReport`.
    """
    t0 = time.monotonic()
    out = Path(out)
    report = PrepareReport(source=source, out=str(out), found=len(units), filtered=filtered)
    done, meta = existing_keys(out, source)
    todo = [u for u in units if u.key not in done]
    report.skipped_done = len(units) - len(todo)
    sources = dict(meta.get("sources", {}))
    sources[source] = {**(source_meta or {}), "cospeech": __version__}
    workers = default_workers() if workers is None else max(1, int(workers))
    workers = min(workers, max(1, len(todo)))
    outcomes = _outcomes(convert, todo, workers)
    from tqdm import tqdm

    bar = tqdm(total=len(todo), desc=f"prepare {source}", unit="item", disable=not progress,
               dynamic_ncols=True)
    writer, batch, last = None, [], time.monotonic()

    def commit():
        nonlocal writer, batch, last
        if writer is not None:
            writer.close()
            report.batches += 1
            for _, n, secs in batch:
                report.converted, report.clips, report.seconds = (
                    report.converted + 1, report.clips + n, report.seconds + secs)
        writer, batch, last = None, [], time.monotonic()

    try:
        for res in outcomes:
            bar.update()
            report.warnings += [(res.key, w) for w in res.warnings]
            if res.error is not None:
                report.failed.append((res.key, res.error))
                bar.set_postfix(failed=len(report.failed))
                continue
            if writer is None:
                try:
                    writer = CorpusWriter(out, meta={"sources": sources}, append=True)
                except CorpusError as e:
                    raise UserError(str(e)) from None
            try:
                for c in res.clips:
                    c = dict(c)
                    c["meta"] = {**c.get("meta", {}), "source": source, "source_key": res.key,
                                 **({"warnings": res.warnings} if res.warnings else {})}
                    writer.add(**c)
            except (CorpusError, UserError) as e:  # should not happen after check_clip
                writer.abort()
                writer = None
                lost = [k for k, _, _ in batch]
                report.failed.append((res.key, f"corpus refused a clip: {e}"))
                report.failed += [(k, "not committed (its batch was aborted); rerun to retry")
                                  for k in lost]
                batch = []
                continue
            batch.append((res.key, len(res.clips),
                          sum(len(c["dirvec"]) for c in res.clips) / FPS))
            if time.monotonic() - last >= commit_seconds:
                commit()
    finally:
        if hasattr(outcomes, "close"):
            outcomes.close()  # stops the workers now, also on Ctrl-C
        try:
            commit()
        finally:
            bar.close()
            report.elapsed = time.monotonic() - t0
    return report
