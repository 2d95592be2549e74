"""The studio's API handlers: plain functions of the :class:`Studio` state (run in the thread pool).

Each takes the request's parsed JSON (or raw bytes for uploads) and returns
a JSON-able dict, or raises a :class:`~cospeech.errors.UserError` that the
app answers as ``{"error": message}`` (400; 404 for an unknown id, 409 when
the robot is busy).  Nothing is stored unless the whole input checked out.
The routes and statuses are listed in :mod:`.app`.
"""

from __future__ import annotations

import json
import threading
from collections import OrderedDict
from pathlib import Path

import numpy as np

from .. import FPS, SAMPLE_RATE
from ..errors import UserError
from .engine import PRIOR, Engine, positions
from .inputs import check_recording, read_motion_upload, safe_name, timeline
from .jobs import JobQueue
from .robot import RobotLink
from .store import NotFound, StudioStore

#: Uploaded recordings kept in memory for the timeline before they are enrolled (or dropped).
PENDING = 16
EXPORTS = {"npz": "application/octet-stream", "bvh": "text/plain; charset=utf-8",
           "json": "application/json", "mp4": "video/mp4"}


class Studio:
    """Everything the server holds: store, engine (the model), jobs, robot, pending recordings and the
    optional sources (``captures`` folder of Quest takes, ``world`` corpus, ``report`` folder)."""

    def __init__(self, data, *, model: str | None = None, captures=None, world=None, report=None) -> None:
        self.store = StudioStore(data)
        self.engine = Engine(self.store, model)
        self.jobs = JobQueue(self.engine)
        self.robot = RobotLink()
        self.captures = Path(captures).expanduser() if captures else None
        self.world = Path(world).expanduser() if world else None
        self.report = report
        self.pending: OrderedDict[str, object] = OrderedDict()
        self._lock = threading.Lock()
        self._export_lock = threading.Lock()

    def close(self) -> None:
        self.jobs.close()
        self.robot.close()

    # -- info and people ---------------------------------------------------------
    def info(self) -> dict:
        return {**self.engine.describe(), "captures": self.captures is not None, "world": self.world is not None,
                "report": str(self.report) if self.report else None}

    def people(self) -> dict:
        return {"people": self.store.list("people", "person.json")}

    def preview(self, pid: str) -> dict:
        return self.store.read_json("people", pid, "preview.json")

    def delete_person(self, pid: str) -> dict:
        self.store.delete("people", pid)
        return {"deleted": pid}

    # -- enrollment ----------------------------------------------------------------
    def _hold(self, rec) -> dict:
        tl = timeline(rec)
        rid = self.store.new_id("people", "rec")
        with self._lock:
            self.pending[rid] = rec
            while len(self.pending) > PENDING:
                self.pending.popitem(last=False)
        return {"recording": rid, **tl}

    def upload_recording(self, data: bytes, filename: str) -> dict:
        return self._hold(read_motion_upload(data, filename))

    def take_recording(self, body: dict) -> dict:
        from ..data.recording import load_recording

        if self.captures is None:
            raise UserError("the studio was started without --captures DIR (a folder of Quest takes)")
        take = str(body.get("take") or "")
        if not take or "/" in take or take.startswith("."):
            raise NotFound(f"no such capture take: {take[:60]!r}")
        path = self.captures / take
        if not (path / "meta.json").is_file():
            raise NotFound(f"no such capture take: {take[:60]}")
        rec = load_recording(path)
        rec.source = f"capture take {take}"
        return self._hold(check_recording(rec, f"take {take}"))

    def world_recording(self, body: dict) -> dict:
        from ..data.recording import load_recording

        if self.world is None:
            raise UserError("the studio was started without --world CORPUS (a cospeech world make folder)")
        clip = str(body.get("clip") or "")
        rec = load_recording(f"{self.world}::{clip}")
        rec.source = f"world clip {clip}"
        return self._hold(check_recording(rec, f"clip {clip}"))

    def captures_list(self) -> dict:
        from ..capture.store import summary

        if self.captures is None:
            return {"takes": []}
        takes = []
        for p in sorted(self.captures.iterdir()) if self.captures.is_dir() else []:
            if not p.name.startswith(".") and (p / "meta.json").is_file():
                try:
                    s = summary(p)
                except UserError:
                    continue
                takes.append({"take": p.name, "speaker": s.get("speaker"), "seconds": s.get("duration_s")})
        return {"takes": takes}

    def world_list(self) -> dict:
        from ..data.corpus import Corpus

        if self.world is None:
            return {"people": []}
        clips = Corpus(self.world).select(split=("test", "val"))
        people: dict[str, dict] = {}
        for c in clips:
            if c["n_frames"] >= 144:
                people.setdefault(c["speaker"], {"speaker": c["speaker"], "split": c["split"],
                                                 "domain": c["domain"], "clips": []})["clips"].append(c["id"])
        return {"people": list(people.values())}

    def enroll(self, body: dict) -> dict:
        rid = str(body.get("recording") or "")
        with self._lock:
            rec = self.pending.get(rid)
        if rec is None:
            raise NotFound("that recording is no longer held; upload or choose it again")
        start = body.get("start_s")
        try:
            start = None if start is None else float(start)
        except (TypeError, ValueError):
            raise UserError(f"start_s must be a number of seconds, got {str(start)[:20]!r}") from None
        person = self.engine.enroll(rec, body.get("name") or rec.speaker or "person", start)
        with self._lock:
            self.pending.pop(rid, None)
        return person

    # -- speech ----------------------------------------------------------------
    def upload_speech(self, data: bytes, filename: str, source: str) -> dict:
        return self.engine.speech_from_upload(data, filename, "microphone" if source == "microphone" else "upload")

    def tts(self, body: dict) -> dict:
        return self.engine.speech_from_text(body.get("text"), body.get("voice") or "en-us")

    def speech_wav(self, sid: str) -> bytes:
        return (self.store.path("speech", sid) / "speech.wav").read_bytes()

    # -- generation ----------------------------------------------------------------
    def generate(self, body: dict) -> dict:
        settings = self.engine.settings(body)
        people = body.get("people")
        if not isinstance(people, list) or not all(isinstance(p, str) for p in people):
            raise UserError("people must be a list of person ids (or \"prior\")")
        job = self.jobs.submit(str(body.get("speech") or ""), people, settings)
        return {"job": job.id, "settings": settings}

    def result(self, rid: str) -> dict:
        from ..io import load_motion, load_trajectory
        from ..robot import NAO

        folder = self.store.path("results", rid)
        meta = json.loads((folder / "result.json").read_text())
        tracks = []
        for i, t in enumerate(meta["tracks"]):
            dv = load_motion(folder / f"track{i}.npz").dirvec
            tr = load_trajectory(folder / f"track{i}_nao.json")
            tracks.append({**t, "positions": positions(dv).tolist(), "nao": np.round(tr.angles, 4).tolist(),
                           "nao_positions": np.round(NAO.forward_kinematics(tr.angles), 4).tolist()})
        return {**meta, "fps": FPS, "tracks": tracks}

    def result_audio(self, rid: str) -> bytes:
        return self._speech_path(rid).read_bytes()

    def _speech_path(self, rid: str) -> Path:
        """The WAV of a result's speech: its stored speech, else written beside it from track 0's audio."""
        from ..audio import save_wav

        folder = self.store.path("results", rid)
        meta = json.loads((folder / "result.json").read_text())
        if meta.get("speech"):
            return self.store.path("speech", meta["speech"]) / "speech.wav"
        wav = folder / "speech.wav"
        if not wav.is_file():
            save_wav(wav, self._track(rid, 0)[1])
        return wav

    def _track(self, rid: str, i: int):
        from ..io import load_motion

        folder = self.store.path("results", rid)
        meta = json.loads((folder / "result.json").read_text())
        if not 0 <= i < len(meta["tracks"]):
            raise NotFound(f"result {rid} has no track {i}")
        m = load_motion(folder / f"track{i}.npz")
        return m.dirvec, np.asarray(m.extra["audio"], np.float32), meta

    def export(self, rid: str, track: str, fmt: str) -> tuple[bytes, str, str]:
        """(bytes, content type, file name) of one export of a result's track."""
        from ..data.bvh import write_bvh
        from ..render import render_video

        if fmt not in EXPORTS:
            raise NotFound(f"no export format {fmt[:10]!r} (npz, bvh, json, mp4)")
        folder = self.store.path("results", rid)
        i = int(track) if track.isdigit() else -1
        dv, audio, meta = self._track(rid, i)
        stem = f"{rid}-{safe_name(meta['tracks'][i]['label'], 'track')}"
        if fmt == "npz":
            return (folder / f"track{i}.npz").read_bytes(), EXPORTS[fmt], f"{stem}.npz"
        if fmt == "json":
            return (folder / f"track{i}_nao.json").read_bytes(), EXPORTS[fmt], f"{stem}_nao.json"
        out = folder / f"export{i}.{fmt}"
        with self._export_lock:
            if not out.is_file():
                if fmt == "bvh":
                    write_bvh(out, dv, fps=FPS)
                else:  # every track of the result side by side, with the speech (an MP4 of the view)
                    motions = [self._track(rid, j)[0] for j in range(len(meta["tracks"]))]
                    render_video(motions, out, labels=[t["label"] for t in meta["tracks"]], fps=FPS,
                                 audio=audio, sr=SAMPLE_RATE, progress=False)
        return out.read_bytes(), EXPORTS[fmt], f"{stem}.{fmt}"

    # -- robot -----------------------------------------------------------------
    def robot_play(self, body: dict) -> dict:
        from ..io import load_trajectory

        rid = str(body.get("result") or "")
        try:
            i = int(body.get("track") or 0)
        except (TypeError, ValueError):
            raise UserError(f"track must be a track number, got {str(body.get('track'))[:20]!r}") from None
        dv, _, meta = self._track(rid, i)
        folder = self.store.path("results", rid)
        wav = self._speech_path(rid)
        traj = load_trajectory(folder / f"track{i}_nao.json")
        state = self.robot.play(traj, str(wav), body.get("url"), meta["tracks"][i]["label"])
        return {k: v for k, v in state.items() if k != "plan"}

    def robot_status(self) -> dict:
        return self.robot.status()

    # -- compare ---------------------------------------------------------------
    def compare(self, body: dict) -> dict:
        from .compare import summary

        path = body.get("path") or self.report
        if not path:
            raise UserError("give a report folder (or its metrics.json), e.g. demo_out")
        s = summary(path)
        self.report = s["folder"]
        return s

    def compare_figure(self, name: str) -> bytes:
        from .compare import figure

        if not self.report:
            raise NotFound("no report is open")
        return figure(self.report, name)

    def compare_speaker(self, body: dict) -> dict:
        """A result holding real / ours / wrong / prior for one test speaker of the open report: from the
        report's motions when it has them, else ours/wrong/prior are generated (a job)."""
        from .compare import condition_motion, evaluation_clip, summary

        if not self.report:
            raise NotFound("no report is open")
        spk = str(body.get("speaker") or "")
        info = next((s for s in summary(self.report)["speakers"] if s["speaker"] == spk), None)
        if info is None:
            raise NotFound(f"{spk[:40]} is not a test speaker of this report")
        if set(info["have"]) >= {"real", "ours", "wrong", "prior"}:
            motions, audio = [], None
            for c in ("real", "ours", "wrong", "prior"):
                dv, a = condition_motion(self.report, spk, c)
                motions.append(dv)
                audio = audio if audio is not None else a
            if audio is None:
                raise UserError(f"the report's motions for {spk} hold no speech")
            return {"result": self._store_conditions(spk, info, motions, audio)}
        return self._generate_conditions(spk, info, evaluation_clip(self.report, spk))

    def _store_conditions(self, spk: str, info: dict, motions: list, audio: np.ndarray) -> str:
        from .jobs import Job, save_result

        n = min(len(m) for m in motions)
        labels = ["real", "ours", f"wrong ({info['wrong_style']})" if info["wrong_style"] else "wrong", "prior"]
        job = Job(self.store.new_id("results", spk), "", ["ours", "wrong", PRIOR], {"report": self.report},
                  fixed=[("real", motions[0])])
        return save_result(self.engine, job, [m[:n] for m in motions], labels, audio)

    def _generate_conditions(self, spk: str, info: dict, clip) -> dict:
        from ..style import load_style

        _, real, audio = clip
        styles = []
        for label, who in (("ours", spk), (f"wrong ({info['wrong_style']})", info["wrong_style"])):
            f = Path(self.report) / "styles" / f"{who}.style.npz"
            if not who or not f.is_file():
                raise UserError(f"the report holds no style for {who or 'the wrong-style owner'}; "
                                "enroll the person and generate from the Generate panel")
            styles.append((label, load_style(f)))
        speech = self.engine.store_speech(audio, {"source": "report", "speaker": spk}, spk)
        job = self.jobs.submit(speech["id"], [*styles, PRIOR], self.engine.settings({}), fixed=[("real", real)])
        return {"job": job.id}


__all__ = ["EXPORTS", "PENDING", "Studio"]
