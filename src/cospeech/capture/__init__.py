"""Quest 3 capture (paper §III): record natural co-speech motion and audio.

* :mod:`.server` — ``cospeech capture serve``: the WebXR page in
  ``static/`` and the token-protected, chunked upload API
  (:mod:`.app`: routing and API handlers; :mod:`.request`: the streamed
  request body and token check; :mod:`.pages`: static files and the
  ``/sessions`` list).
* :mod:`.store` — takes on disk: resumable chunk uploads, atomic finish.
* :mod:`.session` — the session folder format (``meta.json``,
  ``motion.jsonl``, ``audio.wav``) and its validation; :mod:`.folder` reads
  and writes session folders.
* :mod:`.convert` — a take -> 15 Hz dirvecs on the 43-joint skeleton
  (:mod:`.body`: face joints, estimated torso, two-bone IK).
* :mod:`.review` / :mod:`.anonymize` — excluded intervals; shareable copies
  with identifying metadata removed and the voice transformed.
* :mod:`.synthetic` — takes built from known motion, for tests.

Motion coordinates and audio only: the page never records video.

Recording with a Quest 3 over USB (``adb reverse``; no certificate needed,
since ``http://localhost`` is a secure context):

1. On the headset enable developer mode and hand tracking; connect it by USB
   and accept the debugging prompt (``adb devices`` lists it).
2. ``cospeech capture serve --out takes/`` (listens on 127.0.0.1:8443 and
   prints a token and a URL).
3. ``adb reverse tcp:8443 tcp:8443`` — the headset's ``localhost:8443`` now
   reaches the laptop.
4. In the Quest browser open the printed ``http://localhost:8443/#token=...``,
   press *Allow microphone*, then *Enter immersive capture*; pinch to start,
   pinch and hold ~1 s to stop; review and save.

Over Wi-Fi instead: ``cospeech capture serve --host 0.0.0.0 --out takes/``
serves HTTPS with a self-signed certificate kept in ``takes/.tls/``; open
``https://<laptop-LAN-address>:8443/#token=...`` on the headset, check the
printed SHA-256 fingerprint against the browser's certificate details, and
accept it once.
"""
