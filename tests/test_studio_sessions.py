"""Four real browser sessions generating on one studio server at once (issue #21's load bar).

One server (the shipped model, as tests/test_studio_browser.py), four headless
Chromium sessions, each with its own profile: each opens the token URL, speaks
a typed text and, from its own thread, presses Generate at the same moment
(a barrier).  Every page must reach "done" with all of its windows listed and
no error text, and the server must still answer afterwards.

Measures (prints, does not assert) the per-window time each page lists
("prior: window k/n in X ms") against one session generating alone, and the
ratio; the bar is that it grows at most in proportion to the load (4x).  On
the 2-core CPU box (torch at 1 thread, the four Chromiums drawing on the same
cores) it measured 3.9-4.8x per listed window (about 90 -> 400 ms) and 3-4.5x
from Generate to done, so about in proportion, at times a little over.
"""

import json
import re
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from cospeech.studio import make_studio_server

from studio_helpers import TOKEN, Client
from test_studio_browser import js_wait, new_driver, text, wait_status

SESSIONS = 4
SPEECH = ("Hello there, and thank you all for coming today. I would like to show you how the robot "
          "moves its arms while it talks, one window of motion after another.")
TIMEOUT = 120.0
WINDOW = re.compile(r"^prior: window (\d+)/(\d+) in (\d+) ms$")


def poll(d, js, timeout, what, every=0.25):
    """``js_wait`` polling less often: four sessions polling every 50 ms would load the 2 cores being measured."""
    end = time.time() + timeout
    while time.time() < end:
        val = d.execute_script(js)
        if val:
            return val
        time.sleep(every)
    return js_wait(d, js, 0.0, what)  # raises, with every status of the page in the message


def press_generate_and_wait(d, timeout=TIMEOUT):
    """Press Generate; wait until the page says done (or fails loudly); ``(wall s, listed windows)``."""
    before = d.execute_script("return window.__studio.genClick")
    t0 = time.perf_counter()
    d.find_element("id", "gen-btn").click()
    # this click's run (genClick moved, its events end) and the status set after them, not the last run's
    log = poll(d, "const T = window.__studio, e = document.getElementById('gen-status'); "
                  "const last = T.events[T.events.length - 1]; "
                  f"return T.genClick !== {json.dumps(before)} && !!last && ['done', 'error'].includes(last.type) && "
                  "(e.classList.contains('error') || (e.classList.contains('ok') && "
                  "e.textContent.startsWith('done in'))) && "
                  "{log: [...document.querySelectorAll('#gen-log li')].map(li => li.textContent)}", timeout, "gen done")
    return time.perf_counter() - t0, log["log"]


def check_page(d, log):
    """The page's own account of a finished generation; the per-window times (ms)."""
    msg = text(d, "gen-status")
    assert msg.startswith("done in") and "ok" in d.find_element("id", "gen-status").get_attribute("class"), msg
    errors = d.execute_script("return [...document.querySelectorAll('.status.error')]"
                              ".map(e => e.id + ': ' + e.textContent)")
    assert errors == [], errors
    ev = d.execute_script("return window.__studio.events")
    windows = [e for e in ev if e["type"] == "window"]
    assert ev[-1]["type"] == "done" and not any(e["type"] == "error" for e in ev), [e["type"] for e in ev]
    rows = [WINDOW.match(line) for line in log]
    assert rows and all(rows), log
    n = int(rows[0].group(2))
    assert n >= 3 and [int(r.group(1)) for r in rows] == list(range(1, n + 1)), log  # every window, in order
    assert len(windows) == n and all(int(r.group(2)) == n for r in rows)
    res = d.execute_script("return window.__studio.result")
    assert [t["label"] for t in res["tracks"]] == ["prior"] and res["tracks"][0]["frames"] > 30 * (n - 1), res
    return [int(r.group(3)) for r in rows]


@pytest.mark.slow
def test_four_browser_sessions_generate_at_once(tmp_path, capsys):
    import torch
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    srv = make_studio_server(tmp_path / "data", port=0, token=TOKEN, quiet=True)
    srv.start_background()
    base = f"http://127.0.0.1:{srv.server_address[1]}/"
    drivers = []
    t_start = time.perf_counter()
    try:
        for k in range(SESSIONS):
            (tmp_path / f"s{k}").mkdir()
            drivers.append(new_driver(tmp_path / f"s{k}"))
        for k, d in enumerate(drivers):  # each session: the token URL, then its speech (typed text)
            d.get(f"{base}#token={TOKEN}")
            js_wait(d, "return document.body.dataset.ready === '1'", 60, f"session {k} ready")
            assert text(d, "token-status") == "token accepted"
            box = d.find_element("id", "tts-text")
            box.clear()
            box.send_keys(SPEECH)
            d.find_element("id", "tts-btn").click()
        for k, d in enumerate(drivers):
            wait_status(d, "speech-status", "ok", TIMEOUT)
            assert d.find_element("id", "gen-person").get_attribute("value") == "prior"  # nobody enrolled
            assert d.find_element("id", "gen-compare").get_attribute("value") == ""

        # one session alone: a warm-up, then the baseline (two runs)
        press_generate_and_wait(drivers[0])
        alone, alone_walls = [], []
        for _ in range(2):
            wall, log = press_generate_and_wait(drivers[0])
            alone_walls.append(wall)
            alone.append(check_page(drivers[0], log))

        # all four at once: each thread waits at the barrier, then presses Generate
        barrier = threading.Barrier(SESSIONS)

        def session(d):
            barrier.wait(30)
            return press_generate_and_wait(d)

        t0 = time.perf_counter()
        with ThreadPoolExecutor(SESSIONS) as pool:
            outcomes = list(pool.map(session, drivers))
        together_wall = time.perf_counter() - t0
        together = [check_page(d, log) for d, (_, log) in zip(drivers, outcomes)]
        assert len({len(t) for t in together + alone}) == 1  # the same speech, the same windows

        # the server still serves, to the API and to every page
        assert Client(base).call("GET", "info")[0] == 200
        for k, d in enumerate(drivers):
            assert d.execute_script("return fetch('/api/info', {headers: {Authorization: 'Bearer ' + arguments[0]}})"
                                    ".then(r => r.status)", TOKEN) == 200, k
            severe = [e for e in d.get_log("browser") if e["level"] == "SEVERE" and "favicon.ico" not in e["message"]]
            assert severe == [], (k, severe)
    finally:
        for d in drivers:
            d.quit()
        srv.shutdown()
        srv.server_close()
        srv.store.close()
        torch.set_num_threads(threads)
    n = len(alone[0])
    per_alone = float(np.mean(alone))
    per_four = float(np.mean(together))
    wall_alone, walls = float(np.mean(alone_walls)), [w for w, _ in outcomes]
    with capsys.disabled():
        print(f"\n[studio] per window as the pages list it ({n} windows a session): one session alone "
              f"{per_alone:.0f} ms, {SESSIONS} sessions at once {per_four:.0f} ms "
              f"(sessions {', '.join(f'{np.mean(t):.0f}' for t in together)}): {per_four / per_alone:.2f}x at "
              f"{SESSIONS}x the load")
        print(f"[studio] Generate -> done: alone {wall_alone:.2f} s, at once {', '.join(f'{w:.2f}' for w in walls)} s "
              f"(all four {together_wall:.2f} s): {np.mean(walls) / wall_alone:.2f}x; "
              f"test {time.perf_counter() - t_start:.0f} s")
