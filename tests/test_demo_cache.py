"""The demo's run cache (cospeech.pipeline.demo.cached_run): cached, retrained, or resumed after a kill."""

import json

import pytest

from cospeech.pipeline.demo import KEY_FILE, PENDING_FILE, cached_run


class Killed(Exception):
    pass


def trainer(log, *, die=False):
    """A stand-in training call: counts its 'steps' in RUN/state, like a run that checkpoints."""
    def make(run):
        state = run / "state"
        before = int(state.read_text()) if state.is_file() else 0
        log.append(before)
        state.write_text(str(before + 1))
        if die:
            raise Killed
        (run / "model.safetensors").write_text("weights")
    return make


def test_a_killed_run_of_the_same_key_resumes_and_another_key_starts_over(tmp_path):
    log = []
    with pytest.raises(Killed):
        cached_run(tmp_path, "prior", "k1", trainer(log, die=True))
    assert json.loads((tmp_path / "prior" / PENDING_FILE).read_text()) == {"key": "k1"}
    run = cached_run(tmp_path, "prior", "k1", trainer(log))  # the same key: the checkpoint is kept
    assert log == [0, 1] and (run / "state").read_text() == "2"
    assert not (run / PENDING_FILE).exists() and json.loads((run / KEY_FILE).read_text())["key"] == "k1"
    cached_run(tmp_path, "prior", "k1", trainer(log))  # finished: cached, not called
    assert log == [0, 1]
    with pytest.raises(Killed):
        cached_run(tmp_path, "prior", "k2", trainer(log, die=True))  # another key: from scratch
    assert log == [0, 1, 0]
    cached_run(tmp_path, "prior", "k3", trainer(log))  # a third key: the k2 leftovers are removed
    assert log == [0, 1, 0, 0]


def test_a_tuning_step_is_never_resumed(tmp_path):
    calls = []

    def tune(run, die=False):
        calls.append(run.exists())
        run.mkdir()
        (run / "partial").write_text("x")
        if die:
            raise Killed
        (run / "model.safetensors").write_text("weights")

    with pytest.raises(Killed):
        cached_run(tmp_path, "model", "t", lambda r: tune(r, die=True), what="tune-guidance")
    cached_run(tmp_path, "model", "t", tune, what="tune-guidance")
    assert calls == [False, False]  # the partial directory was removed before the second try
