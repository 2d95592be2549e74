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
