"""The capture page in real headless Chromium with a WebXR test double.

The double (tests/browser/xr_double.js) replays known 43-joint motion as
WebXR head/hand/body poses; Chromium's fake media device supplies the
microphone.  The test records ~11 s (past the 10 s enrollment cue), stops
with a held pinch, marks an excluded interval in the review panel, and checks
that the server stored a valid take that converts to a 15 Hz clip with audio
whose arm directions match the known motion.

Never skipped: scripts/setup.sh installs Debian's chromium + chromium-driver.
Screenshots go to the test's tmp folder (and to $COSPEECH_SCREENSHOT_DIR if set).
"""

import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from cospeech import skeleton
from cospeech.capture.convert import convert_session
from cospeech.capture.folder import load_session
from cospeech.capture.server import make_server
from cospeech.capture.synthetic import xr_frames

from browser.quest_helpers import ARM_BONES, bone_errors, known_motion, truth_at

CHROMIUM, CHROMEDRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--use-fake-device-for-media-stream",
         "--use-fake-ui-for-media-stream", "--disable-background-networking",
         "--disable-component-update", "--no-first-run", "--window-size=1000,1250"]
DOUBLE = Path(__file__).parent / "browser" / "xr_double.js"
TOKEN = "browser-test-token-0123456789"


def wait_for(driver, js, timeout=20.0, what=""):
    end = time.time() + timeout
    while time.time() < end:
        val = driver.execute_script(js)
        if val:
            return val
        time.sleep(0.1)
    log = driver.find_element("id", "log").text
    raise AssertionError(f"timed out waiting for {what or js}; page log:\n{log}")


def shot(driver, tmp_path, name):
    path = tmp_path / name
    driver.save_screenshot(str(path))
    if os.environ.get("COSPEECH_SCREENSHOT_DIR"):
        shutil.copy(path, Path(os.environ["COSPEECH_SCREENSHOT_DIR"]) / name)
    return path


@pytest.fixture
def driver(tmp_path):
    assert Path(CHROMIUM).exists() and Path(CHROMEDRIVER).exists(), \
        "Chromium is missing: run scripts/setup.sh (installs Debian chromium + chromium-driver)"
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    os.environ.setdefault("SE_OFFLINE", "true")  # never let Selenium Manager download anything
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for f in FLAGS:
        opts.add_argument(f)
    profile = tempfile.mkdtemp(prefix="chromium-", dir=tmp_path)
    opts.add_argument(f"--user-data-dir={profile}")
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    d = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    try:
        yield d
    finally:
        d.quit()


@pytest.mark.slow
def test_capture_page_records_a_take_in_chromium(driver, tmp_path):
    dv = known_motion(450, seed=5)  # 30 s of known motion at 15 Hz
    P = skeleton.dirvec_to_positions(dv)
    from cospeech.capture.session import BODY_JOINTS
    data = {"rate": 30.0, "frames": xr_frames(P, rate=30.0, heading_deg=-20.0), "grantBody": True,
            "bodyNames": list(BODY_JOINTS)}
    srv = make_server(tmp_path / "takes", host="127.0.0.1", port=0, token=TOKEN, quiet=True)
    real_put, calls = srv.store.put_chunk, []

    def flaky_put(*a):  # the 4th-6th uploads fail (500): the page must retry them
        calls.append(a[1:3])
        if 4 <= len(calls) <= 6:
            raise OSError("simulated storage hiccup")
        return real_put(*a)
    srv.store.put_chunk = flaky_put
    srv.start_background()
    try:
        for src in (f"window.__XR_TEST_DATA = {json.dumps(data)};", DOUBLE.read_text()):
            driver.execute_cdp_cmd("Page.addScriptToEvaluateOnNewDocument", {"source": src})
        driver.get(f"http://127.0.0.1:{srv.server_address[1]}/#token={TOKEN}")
        wait_for(driver, "return document.getElementById('xr-status').textContent.includes('available')",
                 what="WebXR support check")
        assert driver.execute_script("return location.hash") == ""  # token moved out of the URL
        wait_for(driver, "return document.getElementById('token-status').textContent === 'token accepted'",
                 what="token check")
        driver.find_element("id", "mic-btn").click()
        wait_for(driver, "return document.getElementById('mic-status').textContent.includes('microphone on')",
                 what="microphone")
        driver.find_element("id", "speaker").send_keys("P07")
        driver.find_element("id", "xr-btn").click()
        wait_for(driver, "return document.getElementById('xr-status').textContent.startsWith('in immersive')",
                 what="immersive session")
        assert driver.execute_script("return window.__xrTest.micBeforeSession") is True
        driver.execute_script("window.__xrTest.pinch('right', 80)")  # a short pinch starts the take
        wait_for(driver, "return document.getElementById('rec').classList.contains('recording')", what="REC")
        wait_for(driver, "return document.getElementById('enroll-label').textContent.startsWith('✓')",
                 timeout=25, what="the 10 s enrollment cue")
        assert "10 s of enrollment captured" in driver.find_element("id", "enroll-label").text
        shot(driver, tmp_path, "capture-recording.png")
        driver.execute_script("window.__xrTest.pinch('right', 300)")  # too short to stop
        time.sleep(0.6)
        assert driver.execute_script("return document.getElementById('rec').classList.contains('recording')")
        driver.execute_script("window.__xrTest.pinch('left', 1000)")  # a held pinch stops it
        wait_for(driver, "return !document.getElementById('review').hidden", timeout=30, what="review panel")
        assert driver.execute_script("return window.__xrTest.ended") is True
        driver.find_element("id", "ex-from").send_keys("0:00")
        driver.find_element("id", "ex-to").send_keys("0:01.5")
        driver.find_element("id", "ex-add").click()
        driver.find_element("id", "review-save").click()
        wait_for(driver, "return document.getElementById('review-status').textContent.startsWith('Saved')",
                 what="review saved")
        shot(driver, tmp_path, "capture-review.png")
        errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
        simulated = [e for e in errors if e["source"] == "network" and "status of 500" in e["message"]]
        assert len(simulated) == 3 and len(errors) == 3, errors  # only the simulated failures
        t_start = driver.execute_script("return window.__xrTest.start")
        page_log = driver.find_element("id", "log").text
        page_frames = int(page_log.split(" after ")[1].split(" frames")[0])
    finally:
        srv.shutdown()
        srv.server_close()

    takes = [p for p in (tmp_path / "takes").iterdir() if not p.name.startswith(".")]
    assert len(takes) == 1 and sorted(p.name for p in takes[0].iterdir()) == ["audio.wav", "meta.json", "motion.jsonl"]
    s = load_session(takes[0])
    m = s.meta
    assert m["speaker"] == "P07" and "body-tracking" in m["features_granted"] and m["reference_space"] == "local-floor"
    assert m["excluded"] == [[0.0, 1.5]] and m["joints"]["body"] == list(BODY_JOINTS)
    dur = s.t[-1] - s.t[0]
    assert 10.0 < dur < 25.0 and m["motion"]["tracked"]["left"] == 1.0 and m["motion"]["tracked"]["body"] == 1.0
    assert len(s.t) == page_frames and np.median(np.diff(s.t)) < 0.05  # no frame lost to the failed uploads
    assert len(calls) > len(set(calls)) >= 20  # retried chunks, at least ~1 motion + 1 audio chunk a second
    assert abs(m["audio"]["duration_s"] - dur) < 1.0 and m["audio"]["sample_rate"] >= 16000
    audio, _ = s.audio()
    assert np.abs(audio).max() > 0.01  # the fake microphone's beeps arrived

    take = convert_session(s)
    (a, b), = take.segments(34)
    assert abs(take.t0 + a / 15 - 1.5) < 0.07 and b == len(take.dirvec)
    clip_audio = take.audio_for(a, b)
    assert len(clip_audio) == round((b - a) / 15 * 16000) and np.abs(clip_audio).max() > 0.01
    times = take.t0 + np.arange(a, b) / 15 + (m["clock"]["epoch_performance_ms"] - t_start) / 1000
    err = bone_errors(take.dirvec[a:b], truth_at(P, times))
    assert np.median(err[:, ARM_BONES]) < 3 and np.percentile(err[:, ARM_BONES], 95) < 8, \
        np.percentile(err[:, ARM_BONES], [50, 95, 100])
    skeleton.check_ted_frame(take.dirvec[a:b])
