"""The capture server: token, validation, limits, ids, dropped uploads, finish, resume."""

import http.client
import json
import socket
import ssl
import time

import numpy as np
import pytest

from cospeech.capture import store as store_mod
from cospeech.capture.folder import load_session
from cospeech.capture.server import make_server
from cospeech.capture.session import BODY_JOINTS
from cospeech.capture.synthetic import client_meta, xr_frames
from cospeech import skeleton

from browser.quest_helpers import known_motion
from conftest import sigint_default

TOKEN = "t" * 24


def start(root, **kw):
    srv = make_server(root, host="127.0.0.1", port=0, token=TOKEN, quiet=True, **kw)
    srv.start_background()
    return srv


@pytest.fixture
def srv(tmp_path):
    s = start(tmp_path / "takes")
    yield s
    s.shutdown()
    s.server_close()


def call(srv, method, path, body=None, token=TOKEN, ctype="application/json", headers=None):
    c = http.client.HTTPConnection("127.0.0.1", srv.server_address[1], timeout=20)
    h = {"Content-Type": ctype, **(headers or {})}
    if token is not None:
        h["Authorization"] = f"Bearer {token}"
    if isinstance(body, (dict, list)):
        body = json.dumps(body).encode()
    c.request(method, path, body=body, headers=h)
    r = c.getresponse()
    data = r.read()
    c.close()
    try:
        return r.status, json.loads(data)
    except ValueError:
        return r.status, data


@pytest.fixture(scope="module")
def frames():
    P = skeleton.dirvec_to_positions(known_motion(45))  # 3 s
    return xr_frames(P, rate=30)


def motion_chunks(frames, n=3):
    k = len(frames) // n
    parts = [frames[i * k:(i + 1) * k] if i < n - 1 else frames[i * k:] for i in range(n)]
    return ["".join(json.dumps(f) + "\n" for f in p).encode() for p in parts]


def audio_chunks(seconds=3.0, sr=48000, n=3):
    x = (0.2 * np.sin(2 * np.pi * 220 * np.arange(int(seconds * sr)) / sr) * 32767).astype("<i2")
    return [c.tobytes() for c in np.array_split(x, n)]


def create(srv, **kw):
    st, j = call(srv, "POST", "/api/sessions", client_meta(**kw))
    assert st == 201, j
    return j["id"]


def upload_all(srv, sid, frames):
    for i, c in enumerate(motion_chunks(frames)):
        assert call(srv, "PUT", f"/api/sessions/{sid}/motion/{i}", c, ctype="application/x-ndjson")[0] == 200
    for i, c in enumerate(audio_chunks()):
        assert call(srv, "PUT", f"/api/sessions/{sid}/audio/{i}", c, ctype="application/octet-stream")[0] == 200


def test_full_take_roundtrip(srv, frames):
    sid = create(srv)
    upload_all(srv, sid, frames)
    st, j = call(srv, "GET", f"/api/sessions/{sid}")
    assert st == 200 and j["state"] == "recording" and j["motion_chunks"] == [0, 1, 2]
    st, j = call(srv, "POST", f"/api/sessions/{sid}/finish",
                 {"motion_chunks": 3, "audio_chunks": 3, "excluded": [[0.0, 0.5]]})
    assert st == 200, j
    assert j["frames"] == len(frames) and abs(j["audio_s"] - 3.0) < 1e-3 and j["excluded"] == [[0.0, 0.5]]
    folder = srv.store.root / sid
    assert sorted(p.name for p in folder.iterdir()) == ["audio.wav", "meta.json", "motion.jsonl"]
    assert not (srv.store.partial / sid).exists()
    s = load_session(folder)
    assert len(s.t) == len(frames) and s.body_names == BODY_JOINTS
    assert s.meta["clock"]["audio_t0_s"] == 0.0 and s.meta["device"]["user_agent"]
    assert call(srv, "GET", "/api/sessions")[1]["sessions"][0]["id"] == sid
    st, j = call(srv, "POST", f"/api/sessions/{sid}/finish", {"motion_chunks": 3, "audio_chunks": 3})
    assert st == 200 and j["already_finished"]
    st, j = call(srv, "PUT", f"/api/sessions/{sid}/review", {"excluded": [[1, 2], [0, 0.5]]})
    assert st == 200 and j["excluded"] == [[0.0, 0.5], [1.0, 2.0]]
    assert call(srv, "PUT", f"/api/sessions/{sid}/motion/3", motion_chunks(frames)[0])[0] == 409


def test_pages_and_static_files(srv):
    st, body = call(srv, "GET", "/", token=None)
    assert st == 200 and b"Co-speech capture" in body
    for name in ("capture.js", "audio.js", "pcm-worklet.js", "style.css"):
        assert call(srv, "GET", f"/{name}", token=None)[0] == 200
    for bad in ("/../../etc/passwd", "/static/../server.py", "/%2e%2e/%2e%2e/etc/passwd", "/session.py"):
        assert call(srv, "GET", bad, token=None)[0] == 404
    assert call(srv, "GET", "/sessions", token=None)[0] == 401
    st, body = call(srv, "GET", f"/sessions?token={TOKEN}", token=None)
    assert st == 200 and b"Takes (0)" in body


def test_bad_token_is_401_everywhere(srv, frames):
    sid = create(srv)
    chunk = motion_chunks(frames)[0]
    for token in (None, "", "wrong-token-wrong-token", TOKEN + "x"):
        for method, path, body in (("POST", "/api/sessions", client_meta()), ("GET", "/api/sessions", None),
                                   ("GET", f"/api/sessions/{sid}", None),
                                   ("PUT", f"/api/sessions/{sid}/motion/0", chunk),
                                   ("POST", f"/api/sessions/{sid}/finish", {"recover": True})):
            st, j = call(srv, method, path, body, token=token)
            assert st == 401 and "token" in j["error"], (token, method, path)
    assert call(srv, "GET", f"/api/sessions/{sid}")[1]["motion_chunks"] == []
    assert len(list(srv.store.partial.iterdir())) == 1


def test_malformed_json_and_schema_errors_are_400(srv, frames):
    sid = create(srv)
    good = json.dumps(frames[0])
    cases = {
        good + "\n{\"t\": 1.0, \"head\": nul": "line 2: malformed JSON",
        "not json at all": "line 1: malformed JSON",
        json.dumps({**frames[0], "extra": 1}): "unknown field",
        json.dumps({**frames[0], "t": "soon"}): "must be a number",
        good + "\n" + good: "does not increase",
        json.dumps({**frames[0], "hands": {"left": None}}): "lacks right",
        json.dumps({**frames[0], "head": {"p": [0, 1.6, 0], "q": [0, 0, 0, 1.3]}}): "not a unit quaternion",
        json.dumps({**frames[0], "body": {"p": [[0, 0, 0]], "q": [[0, 0, 0, 1]]}}): "must list the 19 body joints",
        b"\xff\xfe": "not UTF-8",
        "": "no frames",
    }
    for body, msg in cases.items():
        st, j = call(srv, "PUT", f"/api/sessions/{sid}/motion/0", body.encode() if isinstance(body, str) else body)
        assert st == 400 and msg in j["error"], (body[:40], j)
    st, j = call(srv, "POST", "/api/sessions", b"{\"user_agent\": ")
    assert st == 400 and "malformed JSON" in j["error"]
    bad_meta = client_meta()
    bad_meta["joints"]["hand"] = bad_meta["joints"]["hand"][:-1]
    assert "25 XRHand" in call(srv, "POST", "/api/sessions", bad_meta)[1]["error"]
    assert call(srv, "PUT", f"/api/sessions/{sid}/audio/0", b"\x00\x01\x02")[0] == 400
    assert call(srv, "GET", f"/api/sessions/{sid}")[1]["motion_chunks"] == []


def test_non_finite_numbers_are_400(srv, frames):
    sid = create(srv)
    good = json.dumps(frames[0])
    for bad, msg in (("NaN", "non-finite number NaN"), ("Infinity", "non-finite number Infinity"),
                     ("-Infinity", "non-finite number -Infinity"), ("1e999", "not finite")):
        body = good.replace(json.dumps(frames[0]["hands"]["left"]["p"][3][0]), bad, 1)
        assert body != good
        st, j = call(srv, "PUT", f"/api/sessions/{sid}/motion/0", body.encode())
        assert st == 400 and msg in j["error"], (bad, j)
    st, j = call(srv, "POST", "/api/sessions", json.dumps(client_meta()).replace('"audio_t0_s": 0.0',
                                                                                 '"audio_t0_s": NaN').encode())
    assert st == 400 and "NaN" in j["error"]


def test_order_across_chunks_is_checked(srv, frames):
    sid = create(srv)
    c0, c1, c2 = motion_chunks(frames)
    assert call(srv, "PUT", f"/api/sessions/{sid}/motion/2", c2)[0] == 200  # out of order is fine
    st, j = call(srv, "PUT", f"/api/sessions/{sid}/motion/0", c2)
    assert st == 400 and "not before the start of chunk 2" in j["error"]
    assert call(srv, "PUT", f"/api/sessions/{sid}/motion/0", c0)[0] == 200
    st, j = call(srv, "PUT", f"/api/sessions/{sid}/motion/1", c0)
    assert st == 400 and "not after the end of chunk 0" in j["error"]


def raw_request(srv, head: bytes, body: bytes = b"", close_early=False):
    s = socket.create_connection(("127.0.0.1", srv.server_address[1]), timeout=20)
    s.sendall(head + body)
    if close_early:
        s.close()
        return None
    data = b""
    while chunk := s.recv(65536):
        data += chunk
        if b"\r\n\r\n" in data:
            hdr, _, rest = data.partition(b"\r\n\r\n")
            n = int([ln for ln in hdr.split(b"\r\n") if ln.lower().startswith(b"content-length")][0].split(b":")[1])
            if len(rest) >= n:
                break
    s.close()
    return int(data.split(b" ", 2)[1]), json.loads(data.partition(b"\r\n\r\n")[2])


def test_oversize_chunk_is_413_and_take_cap(tmp_path, frames):
    srv = start(tmp_path / "a")
    try:
        sid = create(srv)
        head = (f"PUT /api/sessions/{sid}/audio/0 HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {TOKEN}\r\n"
                f"Content-Length: {16 * 1024 * 1024 + 2}\r\n\r\n").encode()
        st, j = raw_request(srv, head)
        assert st == 413 and "exceeds" in j["error"]
        exact = bytes(16 * 1024 * 1024)
        assert call(srv, "PUT", f"/api/sessions/{sid}/audio/0", exact)[0] == 200
    finally:
        srv.shutdown(), srv.server_close()
    srv = start(tmp_path / "b", max_take_bytes=200_000)
    try:
        sid = create(srv)
        assert call(srv, "PUT", f"/api/sessions/{sid}/audio/0", bytes(150_000))[0] == 200
        st, j = call(srv, "PUT", f"/api/sessions/{sid}/audio/1", bytes(60_000))
        assert st == 413 and "per-take cap" in j["error"]
        assert call(srv, "GET", f"/api/sessions/{sid}")[1]["audio_chunks"] == [0]
    finally:
        srv.shutdown(), srv.server_close()


def test_path_traversal_ids_are_refused(srv, frames):
    outside = srv.store.root.parent
    before = sorted(p.name for p in outside.iterdir())
    chunk = motion_chunks(frames)[0]
    for bad in ("..", "...", ".partial", "..%2F..%2Fescape", "%2e%2e", "20260101-000000-deadbeef%2F..",
                "20260101-000000-DEADBEEF", "20260101-000000-deadbeef.", "x" * 300, "~", "%00"):
        for method, path, body in (("GET", f"/api/sessions/{bad}", None),
                                   ("PUT", f"/api/sessions/{bad}/motion/0", chunk),
                                   ("POST", f"/api/sessions/{bad}/finish", {"recover": True}),
                                   ("PUT", f"/api/sessions/{bad}/review", {"excluded": []})):
            st, _ = call(srv, method, path, body)
            assert st == 404, (bad, method)
    assert call(srv, "PUT", "/api/sessions/../../escape/motion/0", chunk)[0] in (404, 405)
    assert call(srv, "PUT", "/api/sessions/20260101-000000-deadbeef/../motion/0", chunk)[0] in (404, 405)
    with pytest.raises(store_mod.StoreError):
        srv.store.put_chunk("../../escape", "motion", 0, chunk)
    with pytest.raises(store_mod.StoreError):
        srv.store.put_chunk(create(srv), "../motion", 0, chunk)
    assert sorted(p.name for p in outside.iterdir()) == before


def test_dropped_connection_keeps_accepted_chunks(srv, frames):
    sid = create(srv)
    c0, c1, c2 = motion_chunks(frames)
    a0, a1, a2 = audio_chunks()
    assert call(srv, "PUT", f"/api/sessions/{sid}/motion/0", c0)[0] == 200
    assert call(srv, "PUT", f"/api/sessions/{sid}/audio/0", a0)[0] == 200
    for kind, body in (("motion", c1), ("audio", a1)):
        head = (f"PUT /api/sessions/{sid}/{kind}/1 HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {TOKEN}\r\n"
                f"Content-Length: {len(body)}\r\n\r\n").encode()
        raw_request(srv, head, body[:len(body) // 3], close_early=True)
    time.sleep(0.3)
    st, j = call(srv, "GET", f"/api/sessions/{sid}")
    assert j["motion_chunks"] == [0] and j["audio_chunks"] == [0]
    leftovers = [p for p in (srv.store.partial / sid).rglob("*") if p.is_file() and p.name.startswith(".")]
    assert leftovers == []
    assert (srv.store.partial / sid / "motion" / "000000.jsonl").read_bytes().count(b"\n") == c0.count(b"\n")
    st, j = call(srv, "POST", f"/api/sessions/{sid}/finish", {"motion_chunks": 3, "audio_chunks": 3})
    assert st == 409 and "missing: [1, 2]" in j["error"]
    for i, (m, a) in enumerate(((c1, a1), (c2, a2)), 1):
        assert call(srv, "PUT", f"/api/sessions/{sid}/motion/{i}", m)[0] == 200
        assert call(srv, "PUT", f"/api/sessions/{sid}/audio/{i}", a)[0] == 200
    st, j = call(srv, "POST", f"/api/sessions/{sid}/finish", {"motion_chunks": 3, "audio_chunks": 3})
    assert st == 200 and j["frames"] == len(frames)


def test_reupload_is_idempotent_and_conflicts_refused(srv, frames):
    sid = create(srv)
    c0, c1, _ = motion_chunks(frames)
    assert call(srv, "PUT", f"/api/sessions/{sid}/motion/0", c0)[1]["stored"] is True
    st, j = call(srv, "PUT", f"/api/sessions/{sid}/motion/0", c0)
    assert st == 200 and j["stored"] is False
    st, j = call(srv, "PUT", f"/api/sessions/{sid}/motion/0", c1)
    assert st == 409 and "different content" in j["error"]


def test_resume_after_server_restart(tmp_path, frames):
    root = tmp_path / "takes"
    srv = start(root)
    sid = create(srv)
    c = motion_chunks(frames)
    a = audio_chunks()
    for i in (0, 1):
        call(srv, "PUT", f"/api/sessions/{sid}/motion/{i}", c[i])
        call(srv, "PUT", f"/api/sessions/{sid}/audio/{i}", a[i])
    srv.shutdown(), srv.server_close()  # the server "crashes"
    srv = start(root)
    try:
        st, j = call(srv, "GET", f"/api/sessions/{sid}")
        assert j["state"] == "recording" and j["motion_chunks"] == [0, 1] and j["audio_chunks"] == [0, 1]
        call(srv, "PUT", f"/api/sessions/{sid}/motion/2", c[2])
        call(srv, "PUT", f"/api/sessions/{sid}/audio/2", a[2])
        st, j = call(srv, "POST", f"/api/sessions/{sid}/finish", {"recover": True})
        assert st == 200 and j["frames"] == len(frames) and abs(j["audio_s"] - 3.0) < 1e-3
    finally:
        srv.shutdown(), srv.server_close()


def test_finish_is_atomic(srv, frames, monkeypatch):
    sid = create(srv)
    upload_all(srv, sid, frames)
    real = store_mod.write_session

    def failing(out, meta, motion, pcm):
        def broken():
            yield next(iter(pcm))
            raise OSError("disk full (simulated)")
        return real(out, meta, motion, broken())
    monkeypatch.setattr(store_mod, "write_session", failing)
    st, j = call(srv, "POST", f"/api/sessions/{sid}/finish", {"motion_chunks": 3, "audio_chunks": 3})
    assert st == 500 and "intact" in j["error"]
    assert not (srv.store.root / sid).exists()
    assert [p.name for p in srv.store.root.iterdir() if p.name.startswith(".finish")] == []
    st, j = call(srv, "GET", f"/api/sessions/{sid}")
    assert j["state"] == "recording" and j["motion_chunks"] == [0, 1, 2] and j["audio_chunks"] == [0, 1, 2]
    monkeypatch.setattr(store_mod, "write_session", real)
    st, j = call(srv, "POST", f"/api/sessions/{sid}/finish", {"motion_chunks": 3, "audio_chunks": 3})
    assert st == 200 and j["frames"] == len(frames)


def test_finish_reports_missing_and_extra_chunks(srv, frames):
    sid = create(srv)
    c = motion_chunks(frames)
    call(srv, "PUT", f"/api/sessions/{sid}/motion/0", c[0])
    call(srv, "PUT", f"/api/sessions/{sid}/motion/2", c[2])
    call(srv, "PUT", f"/api/sessions/{sid}/audio/0", audio_chunks()[0])
    st, j = call(srv, "POST", f"/api/sessions/{sid}/finish", {"motion_chunks": 3, "audio_chunks": 1})
    assert st == 409 and "motion chunks missing: [1]" in j["error"]
    st, j = call(srv, "POST", f"/api/sessions/{sid}/finish", {"motion_chunks": 1, "audio_chunks": 1})
    assert st == 409 and "beyond" in j["error"]
    st, j = call(srv, "POST", f"/api/sessions/{sid}/finish", {"recover": True})
    assert st == 409 and "missing: [1]" in j["error"]
    assert call(srv, "POST", f"/api/sessions/{sid}/finish", {"bogus": 1})[0] == 400


def test_https_with_generated_certificate(tmp_path):
    srv = start(tmp_path / "takes", tls=True)
    try:
        cert = tmp_path / "takes" / ".tls" / "cert.pem"
        assert cert.is_file() and (tmp_path / "takes" / ".tls" / "key.pem").stat().st_mode & 0o077 == 0
        ctx = ssl.create_default_context(cafile=str(cert))
        c = http.client.HTTPSConnection("localhost", srv.server_address[1], context=ctx, timeout=20)
        c.request("GET", "/api/sessions", headers={"Authorization": f"Bearer {TOKEN}"})
        r = c.getresponse()
        assert r.status == 200 and json.loads(r.read()) == {"sessions": []}
        assert srv.url.startswith("https://")
    finally:
        srv.shutdown(), srv.server_close()


def test_serve_command_prints_token_and_stops_on_ctrl_c(tmp_path):
    import signal
    import subprocess
    import sys

    code = ("import cospeech.cli as c; c.COMMANDS = ('capture',); "
            f"raise SystemExit(c.main(['capture', 'serve', '--out', {str(tmp_path / 'takes')!r}, '--port', '0']))")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=sigint_default)
    try:
        lines = [p.stdout.readline() for _ in range(4)]
        url = lines[0].split("serving ")[1].split()[0]
        token = lines[1].split("token: ")[1].strip()
        assert f"#token={token}" in lines[2] and "adb reverse" in lines[3]
        port = int(url.rsplit(":", 1)[1].strip("/"))
        c = http.client.HTTPConnection("127.0.0.1", port, timeout=20)
        c.request("GET", "/api/sessions", headers={"Authorization": f"Bearer {token}"})
        assert c.getresponse().status == 200
        c.close()
    finally:
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=20)
    assert p.returncode == 0 and "stopped" in out, err


@pytest.mark.slow
def test_concurrent_uploads_with_dropped_chunks(tmp_path):
    """Load: 8 takes of 60 s uploaded at once, ~5 % of chunks dropped mid-body and retried."""
    import threading
    import wave
    from concurrent.futures import ThreadPoolExecutor

    from cospeech.capture.convert import convert_session

    n_takes, seconds, rate, sr = 8, 60, 30, 48000
    # one motion, 60 s plus a frame per take; take k uploads frames k .. k + 60 s (its own times)
    P = skeleton.dirvec_to_positions(known_motion(seconds * 15 + n_takes, seed=11))
    lines = [(json.dumps(f, separators=(",", ":")) + "\n").encode() for f in xr_frames(P, rate=rate)]
    n_frames = seconds * rate
    assert len(lines) >= n_frames + n_takes
    takes = []
    for k in range(n_takes):
        mine = lines[k:k + n_frames]
        motion = [b"".join(mine[i:i + rate]) for i in range(0, n_frames, rate)]  # 1 s chunks
        tone = 110.0 * (k + 1) * np.arange(seconds * sr + sr // 2) / sr  # 60.5 s, a tone of its own
        pcm = (0.2 * np.sin(2 * np.pi * tone) * 32767).astype("<i2").tobytes()
        audio = [pcm[i:i + 2 * sr] for i in range(0, len(pcm), 2 * sr)]  # 1 s chunks
        order = [("motion", i, c) for i, c in enumerate(motion)] + [("audio", i, c) for i, c in enumerate(audio)]
        order.sort(key=lambda x: (x[1], x[0] == "audio"))  # as the page: motion and audio interleaved
        drop = {i for i in range(len(order)) if (i + 7 * k) % 20 == 0}  # 1 chunk in 20, spread over the takes
        takes.append({"motion": motion, "audio": audio, "order": order, "drop": drop})
    n_chunks = sum(len(t["order"]) for t in takes)
    n_dropped = sum(len(t["drop"]) for t in takes)
    assert 0.04 < n_dropped / n_chunks < 0.06

    srv = start(tmp_path / "takes")
    port = srv.server_address[1]
    deadline = time.monotonic() + 50
    stop = threading.Event()
    latencies, stats = [], {"dropped": 0, "bytes": 0, "retried_stored": 0}
    lock = threading.Lock()

    def conn():
        return http.client.HTTPConnection("127.0.0.1", port, timeout=20)

    def request(c, method, path, body=None):
        assert time.monotonic() < deadline, "load test over its time budget"
        c.request(method, path, body=body, headers={"Authorization": f"Bearer {TOKEN}",
                                                    "Content-Type": "application/octet-stream"})
        r = c.getresponse()
        return r.status, json.loads(r.read())

    def drop_mid_body(path, body):
        s = socket.create_connection(("127.0.0.1", port), timeout=20)
        s.sendall((f"PUT {path} HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {TOKEN}\r\n"
                   f"Content-Length: {len(body)}\r\n\r\n").encode() + body[:len(body) // 2])
        s.close()

    def upload(k):
        take, c = takes[k], conn()
        st, j = request(c, "POST", "/api/sessions", json.dumps(client_meta()).encode())
        assert st == 201, j
        sid = take["sid"] = j["id"]
        for i, (kind, n, body) in enumerate(take["order"]):
            path = f"/api/sessions/{sid}/{kind}/{n}"
            dropped = i in take["drop"]
            if dropped:
                drop_mid_body(path, body)
            st, j = request(c, "PUT", path, body)
            assert st == 200, (k, kind, n, j)
            with lock:
                stats["bytes"] += len(body)
                stats["dropped"] += dropped
                stats["retried_stored"] += dropped and j["stored"]
        st, j = request(c, "POST", f"/api/sessions/{sid}/finish",
                        json.dumps({"motion_chunks": len(take["motion"]), "audio_chunks": len(take["audio"])}))
        assert st == 200 and j["frames"] == n_frames, j
        c.close()
        return sid

    def probe():
        while not stop.is_set() and time.monotonic() < deadline:
            t0 = time.monotonic()
            c = conn()
            c.request("GET", "/")
            r = c.getresponse()
            ok = r.status == 200 and b"Co-speech capture" in r.read()
            c.close()
            latencies.append((time.monotonic() - t0, ok))
            stop.wait(0.1)

    try:
        prober = threading.Thread(target=probe, daemon=True)
        t0 = time.monotonic()
        prober.start()
        with ThreadPoolExecutor(n_takes) as pool:
            futures = [pool.submit(upload, k) for k in range(n_takes)]
            sids = [f.result(timeout=max(1.0, deadline - time.monotonic())) for f in futures]
        wall = time.monotonic() - t0
        stop.set()
        prober.join(timeout=20)
        assert srv.store.list() and all(s["state"] == "finished" for s in srv.store.list())
    finally:
        stop.set()
        srv.shutdown()
        srv.server_close()

    mb = stats["bytes"] / 1e6
    lat = np.array([t for t, _ in latencies])
    print(f"\ncapture load: {n_takes} takes x {seconds} s, {n_chunks} chunks ({stats['dropped']} dropped "
          f"mid-body and retried), {mb:.1f} MB in {wall:.1f} s: {mb / wall:.2f} MB/s, "
          f"{n_chunks / wall:.1f} chunks/s; GET / during the load: {len(lat)} answered, "
          f"median {1000 * np.median(lat):.0f} ms, max {1000 * lat.max():.0f} ms")
    assert stats["dropped"] == n_dropped and stats["retried_stored"] == n_dropped  # nothing of a broken body kept
    assert all(ok for _, ok in latencies) and len(lat) >= 5
    assert np.median(lat) < 0.5 and lat.max() < 5.0, lat
    assert len(set(sids)) == n_takes
    for k, sid in enumerate(sids):
        folder = srv.store.root / sid
        assert (folder / "motion.jsonl").read_bytes() == b"".join(takes[k]["motion"])
        with wave.open(str(folder / "audio.wav"), "rb") as w:
            assert w.getframerate() == sr and w.readframes(w.getnframes()) == b"".join(takes[k]["audio"])
        take = convert_session(load_session(folder))
        assert abs(len(take.dirvec) - seconds * 15) <= 2 and np.isfinite(take.dirvec).all()
        skeleton.check_ted_frame(take.dirvec)
    assert not list(srv.store.partial.iterdir())
