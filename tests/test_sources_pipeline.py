"""The shared prepare pipeline: parallel, resumable, failures reported, never partial."""

from __future__ import annotations

import importlib
import os
import warnings

import numpy as np
import pytest

from cospeech import cli, skeleton
from cospeech.data import Corpus, CorpusWriter
from cospeech.data.sources import PREPARE_SOURCES, pipeline
from cospeech.data.sources.common import trim_to_shorter
from cospeech.data.sources.pipeline import Unit, run_prepare
from cospeech.errors import UserError


def fake_clip(key: str, k: int = 0, frames: int = 15) -> dict:
    dv = np.tile(skeleton.normalize_vectors(skeleton.MEAN_DIR_VEC[None]), (frames, 1)).astype(np.float32)
    return {"id": f"fake:{key}:{k}", "speaker": f"spk-{key[0]}", "domain": "mocap", "split": "prior",
            "dirvec": dv, "audio": np.zeros(frames * 16000 // 15, np.float32), "meta": {"k": k}}


def fake_convert(unit: Unit) -> list[dict]:
    """Behaviour chosen by the key: ok / user error / bug / worker death / warning / bad 2nd clip."""
    kind = unit.payload[0]
    if kind == "user":
        raise UserError("this file is broken")
    if kind == "bug":
        raise ZeroDivisionError("division by zero")
    if kind == "die":
        os._exit(3)
    if kind == "interrupt":
        raise KeyboardInterrupt
    if kind == "warn":
        warnings.warn("something odd")
    if kind == "half":  # first clip fine, second not unit vectors: the unit must fail whole
        bad = fake_clip(unit.key, 1)
        bad["dirvec"] = bad["dirvec"] * 2
        return [fake_clip(unit.key, 0), bad]
    if kind == "two":
        return [fake_clip(unit.key, 0), fake_clip(unit.key, 1)]
    return [fake_clip(unit.key)]


def units(*kinds):
    return [Unit(f"{chr(97 + i)}{i}", (k,)) for i, k in enumerate(kinds)]


@pytest.mark.parametrize("workers", [1, 2])
def test_failures_are_reported_and_skipped(tmp_path, workers):
    us = units("ok", "user", "bug", "warn", "half", "two", "ok")
    if workers > 1:
        us.insert(3, Unit("z-dies", ("die",)))
    r = run_prepare("fake", us, fake_convert, tmp_path / "c", workers=workers, progress=False)
    reasons = dict(r.failed)
    assert reasons["b1"] == "this file is broken"
    assert reasons["c2"] == "ZeroDivisionError: division by zero"
    assert "not unit vectors" in reasons["e4"]
    if workers > 1:
        assert reasons["z-dies"] == pipeline.DIED
    assert r.converted == 4 and r.clips == 5 and r.warnings == [("d3", "something odd")]
    c = Corpus(tmp_path / "c")
    # submission order, whatever the timing; the failed units left nothing behind
    assert [e["id"] for e in c.entries] == ["fake:a0:0", "fake:d3:0", "fake:f5:0", "fake:f5:1",
                                            "fake:g6:0"]
    assert c.clip("fake:d3:0").meta["warnings"] == ["something odd"]
    assert c.meta["sources"]["fake"]["cospeech"]
    text = r.summary()
    assert "4 converted: 5 clip(s)" in text and "b1: this file is broken" in text


def test_resumable_and_never_partial_after_an_interrupt(tmp_path):
    us = units("ok", "two", "interrupt", "ok", "ok")
    with pytest.raises(KeyboardInterrupt):
        run_prepare("fake", us, fake_convert, tmp_path / "c", workers=1, progress=False,
                    commit_seconds=0.0)
    c = Corpus(tmp_path / "c")  # what finished before the interrupt is committed, whole
    assert [e["id"] for e in c.entries] == ["fake:a0:0", "fake:b1:0", "fake:b1:1"]
    us[2] = Unit("c2", ("ok",))
    r = run_prepare("fake", us, fake_convert, tmp_path / "c", workers=2, progress=False)
    assert r.skipped_done == 2 and r.converted == 3 and r.batches == 1
    assert len(Corpus(tmp_path / "c")) == 6
    # keys are per source: another source with the same keys is not "done"
    r = run_prepare("other", units("ok"), fake_convert, tmp_path / "c", workers=1, progress=False)
    assert r.converted == 0 and "duplicate clip id" in r.failed[0][1]


def test_a_killed_writer_leaves_the_previous_corpus(tmp_path):
    run_prepare("fake", units("ok"), fake_convert, tmp_path / "c", workers=1, progress=False)
    w = CorpusWriter(tmp_path / "c", append=True)
    w.add(**fake_clip("zz"))
    w._lock.close()  # the process "dies" before close(): nothing is committed
    assert len(Corpus(tmp_path / "c")) == 1
    r = run_prepare("fake", units("ok", "ok"), fake_convert, tmp_path / "c", workers=1, progress=False)
    assert r.skipped_done == 1 and len(Corpus(tmp_path / "c")) == 2


def test_output_checks_and_progress_bar(tmp_path, capsys):
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "x.txt").write_text("mine")
    with pytest.raises(UserError, match="non-empty directory"):
        run_prepare("fake", units("ok"), fake_convert, tmp_path / "busy", progress=False)
    run_prepare("fake", units("ok", "ok"), fake_convert, tmp_path / "c", workers=1, progress=True)
    assert "prepare fake" in capsys.readouterr().err
    r = run_prepare("fake", units("user"), fake_convert, tmp_path / "none", workers=1, progress=False)
    assert not r.ok and not (tmp_path / "none").exists()  # nothing converted: no corpus made


def test_trim_to_shorter():
    dv = np.zeros((150, 126), np.float32)
    with pytest.warns(UserWarning, match="differ by 1.00 s"):
        d, a, mis = trim_to_shorter(dv, np.zeros(16000 * 9, np.float32))
    assert len(d) == 135 and len(a) == 144000 and mis == 1.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        d, a, mis = trim_to_shorter(dv, np.zeros(16000 * 10 + 5000, np.float32))
    assert len(d) == 150 and len(a) == 160000
    with pytest.raises(UserError, match="nothing left"), pytest.warns(UserWarning):
        trim_to_shorter(dv, np.zeros(100, np.float32))


def test_every_source_is_registered_with_a_python_api():
    assert PREPARE_SOURCES[:3] == ("beat", "trinity", "tedx")
    for name in PREPARE_SOURCES:
        mod = importlib.import_module(f"cospeech.data.sources.{name}")
        assert callable(mod.register) and callable(getattr(mod, f"prepare_{name}"))
    parser = cli.build_parser()
    for name in ("beat", "trinity", "tedx"):
        args = parser.parse_args(["data", "prepare", name, "ROOT", "--out", "C"])
        assert args.source == name and callable(args.func)
