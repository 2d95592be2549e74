"""Motion tasks and sounds of the virtual NAO, and its task scheduler.

Holds :class:`_Item` (one motion task or one sound) and :class:`_Scheduler`,
the mixin of :class:`~cospeech.robot.virtual.VirtualNao` that queues
tasks and sounds, kills them and runs the scheduler thread (postponed
tasks start the instant their joints free up).  Times on the monotonic
clock, angles in radians.  Re-exported by :mod:`cospeech.robot.virtual`.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field

import numpy as np

from ..nao.session import _qi


@dataclass
class _Item:
    """One motion task (``joints`` non-empty) or one sound (``joints`` empty).

    ``times[j]``/``targets[j]``: keyframe times relative to the start (s) and
    absolute angles (rad) of joint ``joints[j]``.  ``start_pose``: angle of
    each joint when the task started.  Times on the monotonic clock.
    """

    id: int
    kind: str
    joints: tuple[str, ...]
    times: list[np.ndarray]
    targets: list[np.ndarray]
    received: float
    duration: float
    promise: object = None
    on_done: object = None
    detail: dict = field(default_factory=dict)
    start: float | None = None
    end: float | None = None
    state: str = "queued"  # queued | running | done | killed | stopped
    start_pose: dict = field(default_factory=dict)

    def value(self, joint: str, t: float) -> float:
        """Commanded angle of ``joint`` at monotonic time ``t`` (linear between keyframes)."""
        j = self.joints.index(joint)
        tt = min(t, self.end if self.end is not None else t) - self.start
        xs = np.concatenate([[0.0], self.times[j]])
        ys = np.concatenate([[self.start_pose[joint]], self.targets[j]])
        return float(np.interp(tt, xs, ys))

    def to_json(self, epoch: float) -> dict:
        rel = (lambda t: None if t is None else round(t - epoch, 6))
        d = {"id": self.id, "kind": self.kind, "state": self.state, "joints": list(self.joints),
             "received": rel(self.received), "start": rel(self.start), "end": rel(self.end),
             "duration": round(self.duration, 6), **self.detail}
        if self.joints:
            d["times"] = [np.round(t, 6).tolist() for t in self.times]
            d["angles"] = [np.round(a, 6).tolist() for a in self.targets]
            d["start_pose"] = {k: round(v, 6) for k, v in self.start_pose.items()}
        return d


class _Scheduler:
    """Task queue and scheduler of :class:`~cospeech.robot.virtual.VirtualNao` (uses its lock and state)."""

    # -- tasks ---------------------------------------------------------------------------
    def add_task(self, kind: str, joints, times, targets, *, blocking: bool = True, on_done=None,
                 detail: dict | None = None) -> _Item:
        """Queue a validated motion task (lock held by the caller or not: takes it)."""
        qi = _qi()
        with self._cond:
            item = _Item(id=next(self._ids), kind=kind, joints=tuple(joints),
                         times=[np.asarray(t, dtype=np.float64) for t in times],
                         targets=[np.asarray(a, dtype=np.float64) for a in targets],
                         received=time.monotonic(), duration=max(float(t[-1]) for t in times),
                         promise=qi.Promise() if blocking else None, on_done=on_done, detail=detail or {})
            self._items.append(item)
            self._kick = True
            self._cond.notify_all()
        return item

    def add_sound(self, kind: str, duration: float, detail: dict) -> _Item:
        qi = _qi()
        with self._cond:
            now = time.monotonic()
            item = _Item(id=next(self._ids), kind=kind, joints=(), times=[], targets=[], received=now,
                         duration=float(duration), promise=qi.Promise(), detail=detail, start=now,
                         end=now + float(duration), state="running")
            self._items.append(item)
            self._kick = True
            self._cond.notify_all()
        return item

    def kill(self, joints=None, *, kinds=None, sounds: bool = False, queued: bool = False) -> int:
        """Stop running tasks using ``joints`` (all if None); also queued ones if ``queued``; returns the count."""
        now = time.monotonic()
        joints = None if joints is None else set(joints)
        done = []
        with self._cond:
            for it in self._items:
                if it.state not in ("running", "queued") or (bool(it.joints) == sounds):
                    continue
                if joints is not None and not joints & set(it.joints):
                    continue
                if kinds is not None and it.kind not in kinds:
                    continue
                if it.state == "queued" and not queued:
                    continue
                if it.state == "running":
                    it.end = now
                    for j in it.joints:
                        self._last_end[j] = now
                it.state = "stopped" if sounds else "killed"
                done.append(it)
            self._kick = True
            self._cond.notify_all()
        for it in done:
            self._settle(it)
        return len(done)

    def _settle(self, it: _Item, error: str | None = None) -> None:
        """Complete a finished item's future (outside the lock: qi sends the reply)."""
        if it.promise is None:
            return
        p, it.promise = it.promise, None
        with contextlib.suppress(Exception):
            if error is None:
                p.setValue(it.detail.get("result"))
            else:
                p.setError(error)

    def _run(self) -> None:
        """Scheduler: end tasks whose time is up, start postponed ones the instant their joints free up."""
        while True:
            finished = []
            with self._cond:
                if self._stopping:
                    return
                self._kick = False
                now = time.monotonic()
                changed = True
                while changed:
                    changed = False
                    running = sorted((it for it in self._items if it.state == "running" and it.end <= now),
                                     key=lambda it: it.end)
                    for it in running:
                        it.state = "done"
                        for j in it.joints:
                            self._last_end[j] = max(self._last_end[j], it.end)
                        finished.append(it)
                        changed = True
                    busy: set[str] = {j for it in self._items if it.state == "running" for j in it.joints}
                    for it in self._items:
                        if it.state != "queued":
                            continue
                        if busy & set(it.joints):
                            busy |= set(it.joints)  # FIFO: later tasks on these joints wait too
                            continue
                        start = max([it.received] + [self._last_end[j] for j in it.joints])
                        it.start_pose = {j: self._angle_at(j, start) for j in it.joints}
                        it.start, it.end = start, start + it.duration
                        self._check_start(it)
                        it.state = "running"
                        busy |= set(it.joints)
                        changed = True
                ends = [it.end for it in self._items if it.state == "running"]
                timeout = None if not ends else max(0.0, min(ends) - time.monotonic())
            for it in finished:
                if it.on_done is not None:
                    it.on_done()
                self._settle(it)
            with self._cond:
                if finished:
                    self._cond.notify_all()
                if not (self._stopping or self._kick):
                    self._cond.wait(0.5 if timeout is None else min(timeout, 0.5))
