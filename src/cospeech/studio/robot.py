"""Play a result on a NAO (or the built-in virtual NAO) and record the joint angles it reports.

:class:`RobotLink` plays one track's NAO trajectory (8 arm joints, rad,
15 Hz) with its speech through :class:`cospeech.robot.nao.NaoPlayer` (speech
preloaded, get-ready move, windows streamed, rest at the end), from a
background thread.  Meanwhile a second NAOqi session polls
``ALMotion.getAngles(arm joints, True)`` every 1/15 s; the samples are
timed from t0, the instant window 0 and the speech start (the player asks for
window 1 right after it sent window 0), so the page can draw the reported
angles over the plan on one clock (s).

``url`` empty or ``"virtual"``: a :class:`~cospeech.robot.virtual.VirtualNao`
on a free local port, started on first use and kept for the server's
lifetime.  One utterance at a time; a second request while one plays is a
409.  A real robot needs the speech WAV at the same path on the robot
(NAOqi's ``ALAudioPlayer`` reads its own disk); the virtual NAO reads ours.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from ..errors import UserError
from ..io import NAO_ARM_JOINTS

#: Seconds between two ``getAngles`` polls (15 Hz, the motion's rate).
POLL_S = 1 / 15


class Busy(UserError):
    """The robot is already playing (answered 409)."""


class RobotLink:
    """The studio's robot: at most one utterance playing, its plan and the reported angles."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.virtual = None
        self.state = {"state": "idle"}
        self._thread: threading.Thread | None = None

    def _url(self, url: str | None) -> str:
        if url and url.strip() and url.strip().lower() != "virtual":
            from ..robot.nao.session import normalize_url
            return normalize_url(url)
        if self.virtual is None:
            from ..robot.virtual import VirtualNao
            self.virtual = VirtualNao("tcp://127.0.0.1:0")
            self.virtual.start()
        return self.virtual.url

    def status(self) -> dict:
        with self._lock:
            return dict(self.state)

    def play(self, traj, audio_path: str, url: str | None, label: str) -> dict:
        """Start playing ``traj`` (a :class:`~cospeech.io.Trajectory`) with the WAV ``audio_path``."""
        from ..robot.nao.player import check_windows, split_trajectory

        windows = check_windows(split_trajectory(traj))  # refuse a bad plan before anything moves
        with self._lock:
            if self.state["state"] in ("connecting", "playing"):
                raise Busy("the robot is still playing the last result; wait for it to finish")
            target = self._url(url)
            self.state = {"state": "connecting", "url": target, "label": label, "virtual": self.virtual is not None
                          and target == self.virtual.url,
                          "plan": {"joints": list(NAO_ARM_JOINTS), "times": np.round(traj.times, 4).tolist(),
                                   "angles": np.round(traj.angles, 4).tolist()},
                          "reported": [], "t0": None, "error": None}
            self._thread = threading.Thread(target=self._run, args=(target, windows, audio_path),
                                            name="studio-robot", daemon=True)
            self._thread.start()
            return dict(self.state)

    def _set(self, **kw) -> None:
        with self._lock:
            self.state.update(kw)

    def _run(self, url: str, windows, audio_path: str) -> None:
        from ..robot.nao import NaoPlayer
        from ..robot.nao.session import connect

        t0: list[float] = []
        stop = threading.Event()

        def paced():
            for i, w in enumerate(windows):
                if i == 1 and not t0:
                    t0.append(time.monotonic())
                yield w
            if not t0:
                t0.append(time.monotonic())

        def poll(session):
            try:
                motion = session.service("ALMotion")
            except Exception:
                return
            while not stop.is_set():
                try:
                    a = motion.getAngles(list(NAO_ARM_JOINTS), True)
                except Exception:  # the session closed under us: the utterance is over
                    return
                now = time.monotonic()
                if t0:
                    with self._lock:
                        self.state["reported"].append([round(now - t0[0], 4)] + [round(float(x), 4) for x in a])
                stop.wait(POLL_S)

        session = None
        try:
            session = connect(url)
            poller = threading.Thread(target=poll, args=(session,), name="studio-robot-poll", daemon=True)
            with NaoPlayer(url) as player:
                self._set(state="playing")
                poller.start()
                report = player.play(paced(), audio=audio_path)
            stop.set()
            poller.join(2)
            self._set(state="done", gaps=report.gaps, windows=len(report.windows))
        except Exception as e:  # a UserError / RobotError from the robot: shown in the page
            stop.set()
            msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            self._set(state="error", error=msg)
        finally:
            if session is not None:
                session.close()

    def close(self) -> None:
        if self._thread is not None:
            self._thread.join(15)
        if self.virtual is not None:
            self.virtual.close()
            self.virtual = None


__all__ = ["POLL_S", "Busy", "RobotLink"]
