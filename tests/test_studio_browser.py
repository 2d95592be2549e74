"""The studio page in real headless Chromium, on the shipped models (issue #21's bar).

Goes through the flow and checks what the page shows: enroll from an
uploaded BVH (moving the 9.6-s window) and from a Quest capture take; bad
uploads (truncated BVH, 3-s motion, a 20 MB text file posing as WAV) and a
bad token give a clear message and the server keeps serving; type text, pick
a voice, generate (person vs the prior, same seed) and watch the progress
events window by window; play and orbit; export each format and check the
files (BVH parses, NAO JSON inside the limits, MP4 of the right duration with
an audio track); play on the virtual NAO and see the joint angles come back.

Measures (prints, does not assert) the time from pressing Generate to the first
window appearing.  Screenshots go to the test's tmp folder (and to
$COSPEECH_SCREENSHOT_DIR if set).  Chromium setup as tests/test_capture_browser.py.
"""

import json
import os
import re
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from cospeech.capture.synthetic import write_synthetic_session, xr_frames
from cospeech.data.bvh import read_bvh
from cospeech.io import NAO_ARM_JOINTS, load_trajectory
from cospeech.robot.virtual import JOINTS
from cospeech.skeleton import dirvec_to_positions
from cospeech.studio import make_studio_server

from studio_helpers import TOKEN, Client, bvh_bytes, make_report, npz_bytes
from test_sources_make import world_motion

CHROMIUM, CHROMEDRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--use-fake-device-for-media-stream",
         "--use-fake-ui-for-media-stream", "--disable-background-networking", "--autoplay-policy=no-user-gesture-required",
         "--disable-component-update", "--no-first-run", "--window-size=1400,1500"]


def js_wait(driver, js, timeout=30.0, what=""):
    end = time.time() + timeout
    while time.time() < end:
        val = driver.execute_script(js)
        if val:
            return val
        time.sleep(0.05)
    texts = driver.execute_script("return [...document.querySelectorAll('.status')].map(e => e.id + ': ' + e.textContent)")
    raise AssertionError(f"timed out waiting for {what or js}; statuses: {texts}")


def text(driver, el_id):
    return driver.find_element("id", el_id).text


def wait_status(driver, el_id, kind, timeout=30.0, contains=""):
    """Wait until status ``el_id`` has class ``kind`` (ok / error) and its text holds ``contains``; its text."""
    js_wait(driver, f"const e = document.getElementById('{el_id}'); return e.classList.contains('{kind}') && "
                    f"e.textContent.includes({json.dumps(contains)})", timeout, f"{el_id} {kind} {contains!r}")
    return text(driver, el_id)


def shot(driver, folder, name):
    path = folder / name
    driver.save_screenshot(str(path))
    if os.environ.get("COSPEECH_SCREENSHOT_DIR"):
        shutil.copy(path, Path(os.environ["COSPEECH_SCREENSHOT_DIR"]) / name)
    return path


def new_driver(folder: Path):
    """A headless Chromium with its own profile under ``folder`` and downloads to ``folder/downloads``."""
    assert Path(CHROMIUM).exists() and Path(CHROMEDRIVER).exists(), \
        "Chromium is missing: run scripts/setup.sh (installs Debian chromium + chromium-driver)"
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    os.environ.setdefault("SE_OFFLINE", "true")
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for f in FLAGS:
        opts.add_argument(f)
    opts.add_argument(f"--user-data-dir={tempfile.mkdtemp(prefix='chromium-', dir=folder)}")
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    (folder / "downloads").mkdir()
    opts.add_experimental_option("prefs", {"download.default_directory": str(folder / "downloads"),
                                           "download.prompt_for_download": False})
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)


@pytest.fixture
def driver(tmp_path):
    d = new_driver(tmp_path)
    try:
        yield d
    finally:
        d.quit()


def mp4_info(path) -> tuple[float, bool]:
    """(duration s, has an audio stream) from ffmpeg's description of ``path``."""
    import imageio_ffmpeg
    r = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(path)], capture_output=True,
                       text=True)
    h, m, s = re.search(r"Duration: (\d+):(\d+):([\d.]+)", r.stderr).groups()
    return int(h) * 3600 + int(m) * 60 + float(s), "Audio:" in r.stderr


def wait_download(folder: Path, suffix: str, timeout=60.0) -> Path:
    end = time.time() + timeout
    while time.time() < end:
        done = [p for p in folder.iterdir() if p.name.endswith(suffix)]
        if done and not any(p.name.endswith(".crdownload") for p in folder.iterdir()):
            return done[0]
        time.sleep(0.1)
    raise AssertionError(f"no {suffix} download in {sorted(p.name for p in folder.iterdir())}")


@pytest.mark.slow
def test_studio_flow_in_chromium(driver, tmp_path):
    import torch
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    shots = tmp_path / "shots"
    shots.mkdir()
    files = tmp_path / "files"
    files.mkdir()
    downloads = tmp_path / "downloads"  # made by the driver fixture
    # inputs: a person's BVH, a Quest take of another person, and the bad uploads
    (files / "alice.bvh").write_bytes(bvh_bytes(world_motion(300, 15.0, seed=11), files, "a0.bvh"))
    (files / "truncated.bvh").write_bytes((files / "alice.bvh").read_bytes()[:5000])
    (files / "short.npz").write_bytes(npz_bytes(world_motion(45, 15.0, seed=12)))
    (files / "big.wav").write_bytes(b"this is only text, not a sound file\n" * (20 * 1024 * 1024 // 36))
    dv = world_motion(200, 15.0, seed=13)
    take = write_synthetic_session(tmp_path / "captures", xr_frames(dirvec_to_positions(dv), 15.0, rate=30.0),
                                   np.zeros(int(13.5 * 48000), np.float32), speaker="quinn")
    report = make_report(tmp_path / "report", lambda t, seed: world_motion(t, 15.0, seed=30 + seed))
    srv = make_studio_server(tmp_path / "data", port=0, token=TOKEN, quiet=True, captures=tmp_path / "captures")
    srv.start_background()
    base = f"http://127.0.0.1:{srv.server_address[1]}/"
    timings = {}
    try:
        try:
            driver.execute_cdp_cmd("Browser.setDownloadBehavior", {"behavior": "allow", "downloadPath": str(downloads)})
        except Exception:  # older ChromeDriver: the page-level command
            driver.execute_cdp_cmd("Page.setDownloadBehavior", {"behavior": "allow", "downloadPath": str(downloads)})
        # a bad token: the page says so and offers nothing
        driver.get(f"{base}#token=not-the-token-000000")
        js_wait(driver, "return document.getElementById('token-status').textContent.includes('refused')",
                what="refused token")
        assert driver.execute_script("return location.hash") == ""
        shot(driver, shots, "studio_bad_token.png")
        driver.execute_script("sessionStorage.clear()")
        driver.get("about:blank")  # (a change of fragment alone would not reload the page)
        driver.get(f"{base}#token={TOKEN}")
        js_wait(driver, "return document.body.dataset.ready === '1'", what="page ready")
        assert text(driver, "token-status") == "token accepted"
        store = srv.store.store
        before = store.count()

        # 1. people: bad uploads first, then a BVH with the window moved, then the capture take
        for name, words in (("truncated.bvh", "truncated"), ("short.npz", "too short")):
            driver.find_element("id", "motion-file").send_keys(str(files / name))
            driver.find_element("id", "motion-upload").click()
            msg = wait_status(driver, "people-status", "error", contains=name)
            assert words in msg and "\n" not in msg, msg
            if name == "short.npz":
                shot(driver, shots, "studio_bad_upload.png")
        driver.find_element("id", "motion-file").send_keys(str(files / "alice.bvh"))
        driver.find_element("id", "motion-upload").click()
        wait_status(driver, "people-status", "ok", contains="alice.bvh: 20.0 s of motion")
        driver.execute_script("const r = document.getElementById('enroll-start'); r.value = 4; "
                              "r.dispatchEvent(new Event('input'))")
        assert text(driver, "enroll-range").startswith("4.00–13.60 s")
        name = driver.find_element("id", "person-name")
        name.clear()
        name.send_keys("Alice")
        shot(driver, shots, "studio_enroll_window.png")
        driver.find_element("id", "enroll-btn").click()
        wait_status(driver, "people-status", "ok", contains="enrolled Alice from 4.00 s")
        driver.find_element("id", "take-btn").click()
        wait_status(driver, "people-status", "ok", contains=take.name)
        assert driver.find_element("id", "person-name").get_attribute("value") == "quinn"
        driver.find_element("id", "enroll-btn").click()
        wait_status(driver, "people-status", "ok", contains="enrolled quinn")
        js_wait(driver, "return document.querySelectorAll('#people-list li').length === 2", what="two people")
        names = [e.text for e in driver.find_elements("css selector", "#people-list .person-name")]
        assert names == ["Alice", "quinn"], names

        # 2. speech: the fake WAV is refused, the microphone records, then typed text with a voice
        driver.find_element("id", "speech-file").send_keys(str(files / "big.wav"))
        driver.find_element("id", "speech-upload").click()
        msg = wait_status(driver, "speech-status", "error", 60)
        assert re.search(r"big.wav is 2\d\.\d MB; the studio takes uploads up to 16 MiB", msg), msg
        assert store.count() == {**before, "people": 2}  # nothing stored by the bad uploads
        driver.find_element("id", "mic-btn").click()
        js_wait(driver, "return parseFloat(document.getElementById('mic-status').textContent.split(' ')[1]) >= 1.5",
                what="1.5 s of microphone")
        driver.find_element("id", "mic-btn").click()
        wait_status(driver, "speech-status", "ok", contains="microphone")
        box = driver.find_element("id", "tts-text")
        box.clear()
        box.send_keys("Hello! It is lovely to meet you. Let me show you what I can do.")
        driver.execute_script("document.getElementById('tts-voice').value = 'en-gb-x-rp'")
        driver.find_element("id", "tts-btn").click()
        wait_status(driver, "speech-status", "ok", contains="(en-gb-x-rp)")

        # 3. generate Alice against the prior, same seed; progress arrives window by window
        assert driver.find_element("id", "gs").get_attribute("value") == f"{srv.store.engine.describe()['g_s']:g}"
        driver.execute_script("document.getElementById('gen-compare').value = 'prior'")
        driver.find_element("id", "gen-btn").click()
        js_wait(driver, "return window.__studio.firstWindowMs !== null", what="first window")
        timings["first_window_s"] = driver.execute_script("return window.__studio.firstWindowMs") / 1000
        msg = wait_status(driver, "gen-status", "ok", 60)
        assert msg.startswith("done in"), msg
        ev = driver.execute_script("return window.__studio.events")
        windows = [e for e in ev if e["type"] == "window"]
        n = len([e for e in windows if e["track"] == 0])
        assert n >= 2 and len(windows) == 2 * n and ev[-1]["type"] == "done"
        times = [e["t"] for e in ev]
        assert times == sorted(times) and windows[0]["t"] < ev[-1]["t"]  # shown as they came, before the end
        log = [e.text for e in driver.find_elements("css selector", "#gen-log li")]
        assert len(log) == 2 * n and log[0].startswith("Alice: window 1/") and "prior: window" in log[1], log
        res = driver.execute_script("return window.__studio.result")
        assert [t["label"] for t in res["tracks"]] == ["Alice", "prior"]
        frames = res["tracks"][0]["frames"]
        shot(driver, shots, "studio_generated.png")

        # play, and orbit the 3-D view while it plays
        driver.find_element("id", "play-btn").click()
        js_wait(driver, "return window.__studio.playFrame > 8", what="playback")
        from selenium.webdriver import ActionChains
        view = driver.find_element("css selector", "#views canvas")
        yaw = driver.execute_script("return window.__studio.camera.yaw")
        ActionChains(driver).click_and_hold(view).move_by_offset(80, 10).release().perform()
        assert driver.execute_script("return window.__studio.camera.yaw") > yaw + 0.5  # orbited
        js_wait(driver, "return window.__studio.playFrame > 20", what="more playback")
        shot(driver, shots, "studio_playing.png")
        driver.find_element("id", "play-btn").click()

        # 4. export every format through the page's download buttons
        got = {}
        for fmt, suffix in (("npz", ".npz"), ("bvh", ".bvh"), ("json", "_nao.json"), ("mp4", ".mp4")):
            driver.find_element("id", f"exp-{fmt}").click()
            wait_status(driver, "export-status", "ok", 90, contains=f"{suffix} (")
            got[fmt] = wait_download(downloads, suffix)
        bvh = read_bvh(got["bvh"])
        assert bvh.n_frames == frames and abs(bvh.frame_time - 1 / 15) < 1e-4
        with np.load(got["npz"]) as z:
            assert z["dirvec"].shape == (frames, 126) and int(z["sr"]) == 16000
        traj = load_trajectory(got["json"])
        lo = np.array([JOINTS[j][0] for j in NAO_ARM_JOINTS])
        hi = np.array([JOINTS[j][1] for j in NAO_ARM_JOINTS])
        assert len(traj.angles) == frames and np.all(traj.angles >= lo - 1e-6) and np.all(traj.angles <= hi + 1e-6)
        secs, audio = mp4_info(got["mp4"])
        assert audio and abs(secs - frames / 15) < 0.2, (secs, frames / 15)

        # 5. the virtual NAO plays it; the reported angles come back and are drawn over the plan
        driver.find_element("id", "robot-btn").click()
        msg = wait_status(driver, "robot-status", "ok", 60, contains="played on")
        assert "virtual NAO" in msg and "gaps 0" in msg, msg
        robot = driver.execute_script("return window.__studio.robot")
        assert robot["state"] == "done" and robot["reported"] > 0.8 * frames, robot
        shot(driver, shots, "studio_robot.png")

        # 6. compare: a report's tables and figures; a test speaker's real / ours / wrong / prior
        driver.find_element("id", "tab-compare").click()
        driver.find_element("id", "report-path").send_keys(str(report))
        driver.find_element("id", "report-open").click()
        wait_status(driver, "compare-status", "ok", contains="1 tables, 1 figures, 2 test speakers")
        cells = [e.text for e in driver.find_elements("css selector", "#compare-tables td")]
        assert cells[:3] == ["real (ceiling)", "100.0 ± 0.0", "–"] and "55.0 ± 5.0" in cells, cells
        js_wait(driver, "return document.querySelector('#compare-figures img')?.naturalWidth > 0", what="figure")
        shot(driver, shots, "studio_compare.png")
        driver.find_element("css selector", "#compare-speakers button[data-speaker='spk-a']").click()
        wait_status(driver, "compare-status", "ok", 60, contains="spk-a: real / ours")
        labels = [e.text for e in driver.find_elements("css selector", "#views .view div")]
        assert labels == ["real", "ours", "wrong (spk-b)", "prior", "NAO (ours, retargeted)"], labels
        severe = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
        assert all(re.search(r"status of 4\d\d", e["message"]) for e in severe), severe  # only the refused calls
        assert Client(base).call("GET", "info")[0] == 200  # still serving after all of it
    finally:
        srv.shutdown()
        srv.server_close()
        srv.store.close()
        torch.set_num_threads(threads)
    print(f"\n[studio] Generate -> first window shown: {timings['first_window_s']:.2f} s "
          f"(default sampler, {n} windows x 2 tracks)")
    for p in sorted(shots.iterdir()):
        print(f"[studio] screenshot {p}")
