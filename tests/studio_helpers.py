"""Shared by the studio tests: an HTTP client for the studio API and the bad / good inputs they upload."""

from __future__ import annotations

import io
import json
import urllib.error
import urllib.request

import numpy as np

from cospeech import skeleton
from cospeech.data.bvh import write_bvh

TOKEN = "studio-test-token-0123456789"


class Client:
    """Calls ``/api/...`` of a studio at ``base`` with ``token``; returns ``(status, parsed JSON or bytes)``."""

    def __init__(self, base: str, token: str = TOKEN):
        self.base, self.token = base.rstrip("/"), token

    def call(self, method: str, path: str, body=None, *, raw: bytes | None = None, headers=None, timeout=60):
        h = {"Authorization": f"Bearer {self.token}"} if self.token else {}
        data = None
        if body is not None:
            data = json.dumps(body).encode()
            h["Content-Type"] = "application/json"
        if raw is not None:
            data = raw
        h.update(headers or {})
        req = urllib.request.Request(f"{self.base}/api/{path}", data=data, method=method, headers=h)
        try:
            with urllib.request.urlopen(req, timeout=timeout) as r:
                status, ctype, payload = r.status, r.headers.get("Content-Type", ""), r.read()
        except urllib.error.HTTPError as e:
            status, ctype, payload = e.code, e.headers.get("Content-Type", ""), e.read()
        return status, (json.loads(payload) if ctype.startswith("application/json") else payload)

    def upload(self, path: str, data: bytes, filename: str, **kw):
        return self.call("POST", path, raw=data, headers={"X-Filename": filename}, **kw)

    def events(self, job: str, timeout=120) -> list[dict]:
        """The job's server-sent events, read to the end of the stream."""
        req = urllib.request.Request(f"{self.base}/api/jobs/{job}/events",
                                     headers={"Authorization": f"Bearer {self.token}"})
        out = []
        with urllib.request.urlopen(req, timeout=timeout) as r:
            assert r.headers["Content-Type"].startswith("text/event-stream")
            for line in r:
                if line.startswith(b"data: "):
                    out.append(json.loads(line[6:]))
        return out


def npz_bytes(dirvec, fps=15.0) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, dirvec=np.asarray(dirvec, np.float32), fps=np.float32(fps))
    return buf.getvalue()


def bvh_bytes(dirvec, tmp_path, name="m.bvh") -> bytes:
    p = tmp_path / name
    write_bvh(p, dirvec, fps=15)
    return p.read_bytes()


def mirrored(dirvec) -> np.ndarray:
    """The motion seen in a mirror (x negated): left-handed, what a wrong export gives."""
    v = np.asarray(dirvec, np.float32).reshape(len(dirvec), -1, 3).copy()
    v[..., 0] *= -1
    return v.reshape(len(dirvec), -1)


WRONG_SKELETON_BVH = b"""HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Chest
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 10 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0333333
0 0 0 0 0 0 0 0 0
0 0 0 0 0 0 0 0 0
"""


def unit(dirvec) -> np.ndarray:
    return skeleton.normalize_vectors(np.asarray(dirvec, np.float32))


def make_report(rep, dirvec_fn, audio_seconds: float = 3.0):
    """A small evaluation report folder: metrics.json (one mocap table, two test speakers), a figure, and
    ``videos/spk-a_{real,ours,wrong,prior}.npz`` with speech; ``dirvec_fn(T, seed)`` makes the motions."""
    from cospeech.io import save_motion
    from cospeech.render import save_frame_png

    (rep / "videos").mkdir(parents=True)
    (rep / "figures").mkdir()
    save_frame_png(dirvec_fn(5, 0), rep / "figures" / "main_sra.png")
    n = int(audio_seconds * 16000)
    audio = (0.1 * np.sin(np.arange(n) / 10)).astype(np.float32)
    for k, cond in enumerate(("real", "ours", "wrong", "prior")):
        save_motion(rep / "videos" / f"spk-a_{cond}.npz", dirvec_fn(int(audio_seconds * 15), k), audio=audio,
                    sr=np.int64(16000))
    sra = {"sra": [0.5, 0.6], "fgd": [40.0, 42.0]}
    metrics = {"main": {"mocap": {"chance": 0.5, "ceiling": {"sra": [1.0, 1.0]}, "ours": sra, "prior": sra,
                                  "wrong": {**sra, "owner": [0.5, 0.5]}}},
               "test_sets": {"mocap": {"spk-a": {"evaluation": [["c0", 0, 45]]},
                                       "spk-b": {"evaluation": [["c1", 0, 45]]}}},
               "config": {"seeds": [0, 1], "derangement": {"mocap": {"owner_of": {"spk-a": "spk-b", "spk-b": "spk-a"}}}}}
    (rep / "metrics.json").write_text(json.dumps(metrics))
    return rep
