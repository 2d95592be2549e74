"""Generation jobs: one utterance for one or more tracks, window by window, with progress events.

A :class:`Job` generates the same speech (16 kHz) for each of its tracks (a
person or the prior, same seed) with a :class:`~cospeech.generation.WindowStream`
per track, the tracks interleaved window by window.  Each finished window
appends an event, which the server streams to the page as server-sent events:

``{"type": "start", "n_windows", "tracks": [labels], "seconds"}``
``{"type": "window", "track": i, "k": k, "n_windows", "frame0", "positions": (F, 43, 3), "seconds"}``
    the F new frames at 15 Hz (30 a window; the last window holds the rest),
    and the window's sampling wall time (s).
``{"type": "done", "result": id, "wall_s"}`` / ``{"type": "error", "error": message}``

At the end the motions (``(T, 126)`` unit dirvecs, 15 Hz) are retargeted to
NAO (8 joints, rad) and stored as a result (:mod:`.store`).  Jobs run on a
thread pool of :data:`WORKERS`; events are kept (as JSON text) while the job
is among the :data:`KEEP_JOBS` latest, so a page that reconnects replays them.
"""

from __future__ import annotations

import json
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from .. import FPS, SAMPLE_RATE
from ..errors import UserError

#: Jobs that generate at the same time (more wait in the pool's queue).
WORKERS = 4
#: Jobs remembered (their events) before the oldest finished ones are forgotten.
KEEP_JOBS = 16


class Job:
    """One generation request: ``speech`` id, ``people`` (ids, ``"prior"`` or ``(label, Style)``), checked
    ``settings``; ``fixed``: ``(label, (T, 126) dirvecs)`` tracks shown as they are (a report's real motion)."""

    def __init__(self, jid: str, speech: str, people: list[str], settings: dict, fixed: list | None = None) -> None:
        self.id, self.speech, self.people, self.settings = jid, speech, people, settings
        self.fixed = list(fixed or [])  # [(label, (T, 126) dirvecs)]: tracks shown as they are (e.g. real)
        self.events: list[dict] = []
        self.finished = False
        self.cond = threading.Condition()
        self.created = time.monotonic()

    def emit(self, event: dict) -> None:
        """Record ``event``, serialised once (``(type, JSON text)``): every stream of the job sends the same text."""
        with self.cond:
            self.events.append((event["type"], json.dumps(event, separators=(",", ":"))))
            if event["type"] in ("done", "error"):
                self.finished = True
            self.cond.notify_all()

    def run(self, engine) -> None:
        try:
            self._run(engine)
        except UserError as e:
            self.emit({"type": "error", "error": str(e)})
        except Exception as e:  # a bug: tell the page, keep serving
            self.emit({"type": "error", "error": f"generation failed ({type(e).__name__}: {e})"})

    def _run(self, engine) -> None:
        from ..generation import n_frames_for, n_windows_for
        from .engine import positions

        t0 = time.perf_counter()
        audio = engine.speech_audio(self.speech)
        total = n_frames_for(len(audio))
        n = n_windows_for(total)
        labels = [engine.label(p) for p in self.people]
        gens = [engine.generator(p, self.settings) for p in self.people]
        fixed = [(lab, m[:total]) for lab, m in self.fixed]
        self.emit({"type": "start", "n_windows": n, "tracks": [lab for lab, _ in fixed] + labels, "frames": total,
                   "seconds": round(len(audio) / SAMPLE_RATE, 3)})
        for j, (_, m) in enumerate(fixed):
            self.emit({"type": "window", "track": j, "k": -1, "n_windows": n, "frame0": 0,
                       "positions": positions(m).tolist(), "seconds": None, "fixed": True})
        secs: list[list[float]] = [[] for _ in gens]
        streams = [g.stream(callback=lambda info, i=i: secs[i].append(info.seconds)) for i, g in enumerate(gens)]
        parts: list[list[np.ndarray]] = [[] for _ in gens]
        fed = [0] * len(gens)
        while any(not s.closed for s in streams):
            for i, s in enumerate(streams):
                if s.closed:
                    continue
                need = s.next_window_needs
                if need <= len(audio):
                    frames = s.push(audio[fed[i]:need])
                    fed[i] = need
                else:  # the audio ends inside the next window: push the rest, run the last window(s)
                    head = s.push(audio[fed[i]:]) if fed[i] < len(audio) else np.zeros((0, 126), np.float32)
                    fed[i] = len(audio)
                    frames = np.concatenate([head, s.flush()])
                frame0 = sum(len(p) for p in parts[i])
                parts[i].append(frames)
                self.emit({"type": "window", "track": len(fixed) + i, "k": s.windows_done - 1, "n_windows": n,
                           "frame0": frame0, "positions": positions(frames).tolist() if len(frames) else [],
                           "seconds": round(secs[i][-1], 4) if secs[i] else None})
        motions = [m for _, m in fixed] + [np.concatenate(p) for p in parts]
        result = save_result(engine, self, motions, [lab for lab, _ in fixed] + labels, audio)
        self.emit({"type": "done", "result": result, "wall_s": round(time.perf_counter() - t0, 3),
                   "window_seconds": secs})


def save_result(engine, job: Job, motions: list[np.ndarray], labels: list[str], audio: np.ndarray) -> str:
    """Store a finished job's motions (with the speech) and NAO trajectories as a result; its id."""
    from ..io import save_motion, save_trajectory
    from ..robot import retarget

    rid = job.id
    trajs = [retarget(m, check=False) for m in motions]
    writers = {}
    for i, (m, tr) in enumerate(zip(motions, trajs)):
        writers[f"track{i}.npz"] = lambda p, m=m: save_motion(p, m, fps=FPS, audio=audio, sr=np.int64(SAMPLE_RATE))
        writers[f"track{i}_nao.json"] = lambda p, tr=tr: save_trajectory(p, tr)
    meta = {"id": rid, "speech": job.speech, "frames": int(len(motions[0])),
            "tracks": [{"person": p if isinstance(p, str) else None, "label": lab}
                       for p, lab in zip(["real"] * len(job.fixed) + job.people, labels)],
            "settings": job.settings, "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    engine.store.write("results", rid, {"result.json": meta}, writers=writers)
    return rid


class JobQueue:
    """The running and recent jobs, executed on a pool of :data:`WORKERS` threads."""

    def __init__(self, engine, workers: int = WORKERS) -> None:
        self.engine = engine
        self.pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="studio-gen")
        self.jobs: dict[str, Job] = {}
        self._lock = threading.Lock()

    def submit(self, speech: str, people: list[str], settings: dict, fixed: list | None = None) -> Job:
        eng = self.engine
        eng.store.path("speech", speech)  # 404 before queueing
        if not people or len(people) > 4:
            raise UserError("choose one to four people (or the prior) to generate for")
        for p in people:  # ids must exist; (label, Style) pairs come from the server itself
            if isinstance(p, str) and p != "prior":
                eng.store.path("people", p)
        job = Job(eng.store.new_id("results", "gen"), speech, list(people), settings, fixed)
        with self._lock:
            self.jobs[job.id] = job
            done = [j for j in self.jobs.values() if j.finished]
            for old in done[:max(0, len(self.jobs) - KEEP_JOBS)]:
                self.jobs.pop(old.id, None)
        self.pool.submit(job.run, eng)
        return job

    def get(self, jid: str) -> Job:
        from .store import NotFound
        job = self.jobs.get(jid)
        if job is None:
            raise NotFound(f"no such generation job: {str(jid)[:60]}")
        return job

    def close(self) -> None:
        self.pool.shutdown(wait=False, cancel_futures=True)


__all__ = ["KEEP_JOBS", "WORKERS", "Job", "JobQueue", "save_result"]
