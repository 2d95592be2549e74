"""The studio's HTTP API without a browser: the token, bad uploads, the whole flow, four clients at once.

A real server (``make_studio_server`` on a free port, the shipped model) is
driven over HTTP.  Every bad upload must answer 4xx with a one-line
message, store nothing, and leave the server serving.
"""

import json
import threading
import time

import numpy as np
import pytest

from cospeech.io import load_trajectory
from cospeech.robot.virtual import JOINTS
from cospeech.io import NAO_ARM_JOINTS
from cospeech.studio import make_studio_server

from conftest import smooth_dirvec
from studio_helpers import TOKEN, WRONG_SKELETON_BVH, Client, bvh_bytes, make_report, mirrored, npz_bytes


@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    import torch
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    from cospeech.capture.synthetic import write_synthetic_session, xr_frames
    from cospeech.skeleton import dirvec_to_positions
    from test_sources_make import world_motion

    root = tmp_path_factory.mktemp("studio")
    frames = xr_frames(dirvec_to_positions(world_motion(170, 15.0, seed=2)), 15.0, rate=30.0)
    write_synthetic_session(root / "caps", frames, np.zeros(int(11.5 * 48000), np.float32), speaker="quinn",
                            excluded=[(1.0, 1.5)])
    srv = make_studio_server(root / "data", port=0, token=TOKEN, quiet=True, captures=root / "caps")
    srv.start_background()
    try:
        yield srv, Client(f"http://127.0.0.1:{srv.server_address[1]}")
    finally:
        srv.shutdown()
        srv.server_close()
        srv.store.close()
        torch.set_num_threads(n)


def stored(srv):
    return srv.store.store.count()


def one_line_error(status, body, code=None, *, paths=False):
    """The message of a 4xx answer: one line, no traceback, no server temp path (unless ``paths``)."""
    assert 400 <= status < 500 and (code is None or status == code), (status, body)
    msg = body["error"]
    assert msg and "\n" not in msg and "Traceback" not in msg and (paths or "/tmp/" not in msg), msg
    return msg


def test_every_api_call_needs_the_token(studio):
    srv, c = studio
    for token in ("", "wrong-token-0123456789"):
        bad = Client(c.base, token)
        for method, path in (("GET", "info"), ("GET", "people"), ("POST", "generate"), ("GET", "robot/status"),
                             ("GET", "results/gen-000000"), ("GET", "jobs/gen-000000/events")):
            status, body = bad.call(method, path, {} if method == "POST" else None)
            assert status == 401 and "token" in body["error"], (path, status, body)
    status, _ = bad.upload("recordings", b"x" * 1000, "a.bvh")
    assert status == 401
    import urllib.request
    with urllib.request.urlopen(c.base + "/") as r:  # the page itself holds no data
        assert r.status == 200 and b"cospeech studio" in r.read()
    assert c.call("GET", "info")[0] == 200


def test_bad_uploads_are_refused_in_plain_words_and_nothing_is_stored(studio, tmp_path):
    srv, c = studio
    before = stored(srv)
    good = smooth_dirvec(200, seed=3)
    nan = good.copy()
    nan[50, 7] = np.nan
    cases = [
        ("truncated.bvh", bvh_bytes(good, tmp_path)[:3000], "truncated"),
        ("short.npz", npz_bytes(smooth_dirvec(45, seed=1)), "too short"),
        ("nan.npz", npz_bytes(nan), "NaN"),
        ("mirror.npz", npz_bytes(mirrored(good)), "mirrored"),
        ("other.bvh", WRONG_SKELETON_BVH, "skeleton"),
        ("notes.txt", b"hello", ".npz or a .bvh"),
    ]
    for name, data, words in cases:
        status, body = c.upload("recordings", data, name)
        msg = one_line_error(status, body, 400)
        assert words.lower() in msg.lower(), (name, msg)
    status, body = c.upload("speech", b"this is not audio\n" * 1000, "talk.wav")
    assert "not a sound file" in one_line_error(status, body, 400)
    status, body = c.upload("speech", b"x" * (20 * 1024 * 1024), "big.wav")
    assert "MB" in one_line_error(status, body, 413)
    for body in ({"recording": "rec-nothere"}, {"recording": ""}):
        one_line_error(*c.call("POST", "people", body), 404)
    one_line_error(*c.call("POST", "speech/tts", {"text": "  "}), 400)
    one_line_error(*c.call("POST", "speech/tts", {"text": "hi", "voice": "xx-nope"}), 400)
    one_line_error(*c.call("POST", "generate", {"speech": "nope-123456", "people": ["prior"]}), 404)
    one_line_error(*c.call("POST", "generate", {"speech": "x", "people": ["prior"], "g_s": "lots"}), 400)
    for take in ("x", "../caps", ".tls"):
        one_line_error(*c.call("POST", "recordings/take", {"take": take}), 404)
    assert "without --world" in one_line_error(*c.call("POST", "recordings/world", {"clip": "a"}), 400)
    status, body = c.call("POST", "people", raw=b"{not json", headers={"Content-Type": "application/json"})
    assert "not JSON" in one_line_error(status, body, 400)
    assert stored(srv) == before
    assert c.call("GET", "info")[0] == 200  # still serving
    cut = bvh_bytes(good, tmp_path)
    status, rec = c.upload("recordings", cut[:len(cut) * 3 // 4], "cut.bvh")  # cut inside MOTION: frames kept, noted
    assert status == 201 and any("frame lines" in w for w in rec["warnings"]), rec["warnings"]


def test_enroll_generate_export_and_play_on_the_virtual_nao(studio, tmp_path):
    srv, c = studio
    status, rec = c.upload("recordings", bvh_bytes(smooth_dirvec(240, seed=4), tmp_path), "alice.bvh")
    assert status == 201 and rec["frames"] == 240 and rec["start_s"] == 0 and len(rec["speed"]) == 240
    one_line_error(*c.call("POST", "people", {"recording": rec["recording"], "start_s": 7.0}), 400)  # past the end
    status, alice = c.call("POST", "people", {"recording": rec["recording"], "name": "Alice", "start_s": 2.0})
    assert status == 200 and alice["name"] == "Alice" and alice["start_s"] == 2.0
    assert len(c.call("GET", f"people/{alice['id']}/preview")[1]["positions"]) == 72
    status, sp = c.call("POST", "speech/tts", {"text": "Hello, nice to meet you. Let me show you around.",
                                               "voice": "en-gb-x-rp"})
    assert status == 200 and sp["seconds"] > 2
    status, job = c.call("POST", "generate", {"speech": sp["id"], "people": [alice["id"], "prior"], "seed": 3})
    assert status == 200
    ev = c.events(job["job"])
    assert ev[0]["type"] == "start" and ev[0]["tracks"] == ["Alice", "prior"] and ev[-1]["type"] == "done"
    windows = [e for e in ev if e["type"] == "window"]
    n = ev[0]["n_windows"]
    assert len(windows) == 2 * n and sorted(e["k"] for e in windows if e["track"] == 0) == list(range(n))
    frames = sum(len(e["positions"]) for e in windows if e["track"] == 0)
    assert frames == ev[0]["frames"] and np.array(windows[0]["positions"]).shape[1:] == (43, 3)
    rid = ev[-1]["result"]
    status, res = c.call("GET", f"results/{rid}")
    assert [t["label"] for t in res["tracks"]] == ["Alice", "prior"]
    assert np.array(res["tracks"][0]["nao_positions"]).shape == (frames, 2, 4, 3)
    # the same seed twice: the same motion
    status, job2 = c.call("POST", "generate", {"speech": sp["id"], "people": [alice["id"]], "seed": 3})
    res2 = c.call("GET", f"results/{c.events(job2['job'])[-1]['result']}")[1]
    assert np.allclose(res2["tracks"][0]["positions"], res["tracks"][0]["positions"])
    # exports
    status, data = c.call("GET", f"results/{rid}/export/0/json")
    (tmp_path / "t.json").write_text(json.dumps(data))
    traj = load_trajectory(tmp_path / "t.json")
    lo = np.array([JOINTS[j][0] for j in NAO_ARM_JOINTS])
    hi = np.array([JOINTS[j][1] for j in NAO_ARM_JOINTS])
    assert len(traj.angles) == frames and np.all(traj.angles >= lo - 1e-6) and np.all(traj.angles <= hi + 1e-6)
    assert c.call("GET", f"results/{rid}/export/0/bvh")[1].startswith(b"HIERARCHY")
    one_line_error(*c.call("GET", f"results/{rid}/export/5/npz"), 404)
    one_line_error(*c.call("GET", f"results/{rid}/export/0/gif"), 404)
    # the virtual NAO
    status, st = c.call("POST", "robot/play", {"result": rid, "track": 0, "url": ""})
    assert status == 200 and st["virtual"], st
    assert c.call("POST", "robot/play", {"result": rid, "track": 0})[0] == 409  # one utterance at a time
    deadline = time.time() + 60
    while time.time() < deadline:
        st = c.call("GET", "robot/status")[1]
        if st["state"] in ("done", "error"):
            break
        time.sleep(0.2)
    assert st["state"] == "done" and st["gaps"] == 0, st
    rep = np.array(st["reported"])
    assert len(rep) > 0.8 * frames and rep[:, 0].max() > 0.8 * frames / 15
    plan = np.array(st["plan"]["angles"])
    t = np.array(st["plan"]["times"])
    inside = (rep[:, 0] > 0.2) & (rep[:, 0] < t[-1] - 0.2)
    err = np.abs(rep[inside, 1:] - np.array([np.interp(rep[inside, 0], t, plan[:, j]) for j in range(8)]).T)
    assert np.median(err) < 0.05, np.median(err)  # the robot followed the plan on the plan's clock


def test_four_clients_generate_at_once(studio, capsys):
    srv, c = studio
    sp = c.call("POST", "speech/tts", {"text": "One two three four five six seven eight nine ten eleven twelve."})[1]
    timings = {}

    def one(k):
        job = c.call("POST", "generate", {"speech": sp["id"], "people": ["prior"], "seed": k})[1]
        ev = c.events(job["job"])
        timings[k] = ([e["seconds"] for e in ev if e["type"] == "window"], ev[-1])

    t0 = time.perf_counter()
    one(0)
    alone = time.perf_counter() - t0
    threads = [threading.Thread(target=one, args=(k,)) for k in range(1, 5)]
    t0 = time.perf_counter()
    for th in threads:
        th.start()
    for th in threads:
        th.join(120)
    together = time.perf_counter() - t0
    assert sorted(timings) == [0, 1, 2, 3, 4]
    assert all(ev["type"] == "done" for _, ev in timings.values()), timings
    per_alone = np.mean(timings[0][0])
    per_four = np.mean([s for k in range(1, 5) for s in timings[k][0]])
    with capsys.disabled():
        print(f"\n[studio] one client: {alone:.2f} s, {per_alone * 1e3:.0f} ms/window; four at once: "
              f"{together:.2f} s, {per_four * 1e3:.0f} ms/window ({per_four / per_alone:.1f}x)")


def test_compare_reads_a_report_and_shows_a_test_speaker(studio, tmp_path):
    srv, c = studio
    rep = make_report(tmp_path / "report", lambda t, seed: smooth_dirvec(t, seed=seed))
    assert "no metrics.json" in one_line_error(*c.call("POST", "compare", {"path": str(tmp_path / "x")}), 400, paths=True)
    status, s = c.call("POST", "compare", {"path": str(rep)})
    assert status == 200 and s["figures"] == ["main_sra.png"]
    t = s["tables"][0]
    assert t["name"] == "mocap test set" and t["chance"] == 50.0
    assert [r["condition"] for r in t["rows"]] == ["real (ceiling)", "ours", "wrong", "prior"]
    assert t["rows"][1]["sra"]["mean"] == 55.0 and t["rows"][1]["fgd"]["mean"] == 41.0
    assert [(x["speaker"], len(x["have"]), x["wrong_style"]) for x in s["speakers"]] == [("spk-a", 4, "spk-b"),
                                                                                          ("spk-b", 0, "spk-a")]
    assert c.call("GET", "compare/figure/main_sra.png")[1][:4] == b"\x89PNG"
    status, r = c.call("POST", "compare/speaker", {"speaker": "spk-a"})
    res = c.call("GET", f"results/{r['result']}")[1]
    assert [x["label"] for x in res["tracks"]] == ["real", "ours", "wrong (spk-b)", "prior"]
    assert c.call("GET", f"results/{r['result']}/audio")[1][:4] == b"RIFF"  # the report's speech
    msg = one_line_error(*c.call("POST", "compare/speaker", {"speaker": "spk-b"}), 400, paths=True)
    assert "no world/ corpus" in msg, msg  # nothing to generate spk-b's conditions from
    one_line_error(*c.call("POST", "compare/speaker", {"speaker": "nobody"}), 404)


def test_enroll_from_a_capture_take_skips_its_excluded_frames(studio):
    srv, c = studio
    (take,) = c.call("GET", "captures")[1]["takes"]
    assert take["speaker"] == "quinn" and take["seconds"] > 10
    status, rec = c.call("POST", "recordings/take", {"take": take["take"]})
    assert status == 200 and rec["kind"] == "quest" and 0 in rec["valid"]
    assert rec["start_s"] >= 1.5  # the first 9.6 s of valid frames start after the excluded interval
    msg = one_line_error(*c.call("POST", "people", {"recording": rec["recording"], "start_s": 0.5}), 400)
    assert "excluded or untracked" in msg
    status, p = c.call("POST", "people", {"recording": rec["recording"], "name": "quinn"})
    assert status == 200 and p["start_s"] == rec["start_s"] and p["kind"] == "quest"
    assert c.call("DELETE", f"people/{p['id']}")[0] == 200
    assert p["id"] not in [q["id"] for q in c.call("GET", "people")[1]["people"]]


def test_the_studio_command_prints_a_token_url_and_stops_on_ctrl_c(tmp_path):
    import signal
    import subprocess
    import sys
    import urllib.request

    from conftest import sigint_default
    from cospeech.cli import main

    assert main(["studio", "--port", "70000", "--data", str(tmp_path / "d")]) == 2
    assert main(["studio", "--report", str(tmp_path / "none"), "--data", str(tmp_path / "d")]) == 2
    code = ("import cospeech.cli as c; c.COMMANDS = ('studio',); "
            f"raise SystemExit(c.main(['studio', '--data', {str(tmp_path / 'data')!r}, '--port', '0', '--quiet']))")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=sigint_default, env={**__import__("os").environ, "OMP_NUM_THREADS": "1"})
    try:
        lines = [p.stdout.readline() for _ in range(2)]
        url, token = lines[1].split("open: ")[1].split()[0].split("#token=")
        assert len(token) >= 16 and (tmp_path / "data" / "people").is_dir()
        assert Client(url, "").call("GET", "info")[0] == 401
        assert Client(url, token).call("GET", "info")[0] == 200
        with urllib.request.urlopen(url) as r:
            assert b"studio.js" in r.read()
    finally:
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=30)
    assert p.returncode == 0 and "stopped" in out, err


def test_a_world_person_and_a_report_speaker_generated_on_demand(studio, tmp_path, monkeypatch):
    from cospeech.data.corpus_writer import CorpusWriter
    from cospeech.style import save_style
    from test_sources_make import world_motion

    srv, c = studio
    rep = tmp_path / "report"
    rep.mkdir()
    motions = {spk: world_motion(165, 15.0, seed=20 + k) for k, spk in enumerate(("spk-a", "spk-b"))}
    audio = (0.2 * np.sin(np.arange(11 * 16000) * 0.05) * np.sin(np.arange(11 * 16000) * 3e-4)).astype(np.float32)
    with CorpusWriter(rep / "world", meta={"source": "test"}) as w:
        for spk, dv in motions.items():
            w.add(speaker=spk, domain="mocap", split="test", dirvec=dv, audio=audio)
    (rep / "styles").mkdir()
    for spk, dv in motions.items():
        save_style(rep / "styles" / f"{spk}.style.npz", srv.store.engine.pipe.enroll(dv))
    metrics = {"main": {"mocap": {"chance": 0.5, "ours": {"sra": [0.9]}}},
               "test_sets": {"mocap": {"spk-b": {"evaluation": [["spk-b-00000", 0, 60]]}}},
               "config": {"derangement": {"mocap": {"owner_of": {"spk-b": "spk-a"}}}}}
    (rep / "metrics.json").write_text(json.dumps(metrics))
    monkeypatch.setattr(srv.store, "world", rep / "world")
    people = c.call("GET", "world")[1]["people"]
    assert [(p["speaker"], p["clips"]) for p in people] == [("spk-a", ["spk-a-00000"]), ("spk-b", ["spk-b-00000"])]
    status, rec = c.call("POST", "recordings/world", {"clip": "spk-a-00000"})
    assert status == 200 and rec["speaker"] == "spk-a" and rec["frames"] == 165
    assert c.call("POST", "recordings/world", {"clip": "nope"})[0] == 400
    before = len(c.call("GET", "people")[1]["people"])
    assert c.call("POST", "compare", {"path": str(rep / "metrics.json")})[0] == 200
    status, r = c.call("POST", "compare/speaker", {"speaker": "spk-b"})
    assert status == 200 and "job" in r, r
    ev = c.events(r["job"])
    assert ev[0]["tracks"] == ["real", "ours", "wrong (spk-a)", "prior"] and ev[-1]["type"] == "done", ev[-1]
    res = c.call("GET", f"results/{ev[-1]['result']}")[1]
    assert [len(t["positions"]) for t in res["tracks"]] == [60] * 4
    assert len(c.call("GET", "people")[1]["people"]) == before  # the report's styles are not added as people


def test_the_page_is_every_static_file_with_a_strict_policy(studio):
    import urllib.error
    import urllib.request
    from pathlib import Path

    import cospeech.studio as pkg
    from cospeech.studio.app import CSP, STATIC_FILES

    srv, c = studio
    assert sorted(p.name for p in (Path(pkg.__file__).parent / "static").iterdir()) == sorted(STATIC_FILES)
    for name in STATIC_FILES:
        with urllib.request.urlopen(f"{c.base}/{name}") as r:
            assert r.headers["Content-Security-Policy"] == CSP and len(r.read()) > 100
    html = urllib.request.urlopen(f"{c.base}/").read().decode()
    assert "http://" not in html and "https://" not in html  # nothing fetched from the internet
    for bad in ("/../../etc/passwd", "/static/../app.py", "/%2e%2e/app.py", "/app.py"):
        try:
            urllib.request.urlopen(f"{c.base}{bad}")
            raise AssertionError(bad)
        except urllib.error.HTTPError as e:
            assert e.code == 404, bad
