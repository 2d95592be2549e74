"""The synthetic world: determinism, splits, validity, and calibration."""

import numpy as np
import pytest

from cospeech import skeleton
from cospeech.cli import main
from cospeech.data.corpus import Corpus
from cospeech.data.world import WORLD_PRESETS, WorldPreset, make_world
from cospeech.eval.world_calibration import (energy_speed_correlation, identity_probe,
                                             jerk_by_domain)
from cospeech.data.world.kinematics import pose_dirvec

MINI = WorldPreset(name="mini", encoder_video=2, encoder_clips=1, encoder_seconds=4.0,
                   prior_speakers=1, prior_clips=1, prior_seconds=5.0,
                   test_mocap=1, test_quest=1, test_clips=1, test_seconds=4.0, val_mocap=1, val_quest=0)


@pytest.fixture(scope="session")
def tiny_world(tmp_path_factory):
    path = tmp_path_factory.mktemp("world") / "tiny"
    make_world(path, preset="tiny", seed=0, progress=False)
    return Corpus(path)


def test_deterministic_and_worker_independent(tmp_path):
    make_world(tmp_path / "a", preset=MINI, seed=3, workers=1, progress=False)
    make_world(tmp_path / "b", preset=MINI, seed=3, workers=2, progress=False)
    make_world(tmp_path / "c", preset=MINI, seed=4, workers=1, progress=False)
    a, b, c = Corpus(tmp_path / "a"), Corpus(tmp_path / "b"), Corpus(tmp_path / "c")
    ca, cb, cc = list(a.clips()), list(b.clips()), list(c.clips())
    assert len(ca) == len(cb) == 7
    for x, y in zip(ca, cb):
        assert (x.speaker, x.split, x.domain) == (y.speaker, y.split, y.domain)
        assert np.array_equal(x.dirvec, y.dirvec) and np.array_equal(x.audio, y.audio)
    assert not np.array_equal(ca[0].dirvec[:50], cc[0].dirvec[:50])


def test_demo_world_extends_tiny_with_training_identities():
    """The demo world keeps every tiny clip (same spec -> same synthesis) and adds only training
    identities: more prior speakers and more video identities; its validation and test people are tiny's."""
    from cospeech.data.world.build import clip_specs

    tiny, demo = WORLD_PRESETS["tiny"], WORLD_PRESETS["demo"]
    a, b = {repr(c) for c in clip_specs(tiny, 0)}, {repr(c) for c in clip_specs(demo, 0)}
    assert a < b
    added = [c for c in clip_specs(demo, 0) if repr(c) not in a]
    assert {c.split for c in added} == {"encoder", "prior"}
    assert {(c.domain, c.style.speaker.startswith("syn-m")) for c in added} == {("video", False), ("mocap", True)}
    assert len({c.style.speaker for c in added if c.domain == "video"}) == demo.encoder_video - tiny.encoder_video
    assert len({c.style.speaker for c in added if c.domain == "mocap"}) == demo.prior_speakers - tiny.prior_speakers


def test_population_is_a_constant_shared_by_every_seed():
    """The shape library is a versioned constant, and a world seed draws new people from the same
    distributions: population statistics agree across seeds while the people differ."""
    from cospeech.data.world.build import population
    from cospeech.data.world.population import POPULATION_VERSION, SHAPE_LIBRARY

    assert POPULATION_VERSION == 2 and SHAPE_LIBRARY.shape == (12, 12) and not SHAPE_LIBRARY.flags.writeable
    # golden: any change to the constant must bump POPULATION_VERSION
    assert float(np.abs(SHAPE_LIBRARY).sum()) == pytest.approx(47.815, abs=1e-3)
    big = WorldPreset(name="pop", encoder_video=400, encoder_clips=1, encoder_seconds=4.0, prior_speakers=0,
                      prior_clips=1, prior_seconds=4.0, test_mocap=0, test_quest=0, val_mocap=0, val_quest=0)
    stats = {}
    for seed in (0, 1):
        styles = [st for st, _, _ in population(big, seed)]
        stats[seed] = np.array([[st.amplitude, st.stroke_rate, st.stroke_time, st.width] for st in styles])
    assert not np.allclose(stats[0], stats[1])  # other people
    se = np.sqrt(stats[0].var(0) / 400 + stats[1].var(0) / 400)
    assert (np.abs(stats[0].mean(0) - stats[1].mean(0)) < 4 * se).all()  # the same population


def test_world_records_its_population_version(tiny_world):
    w = tiny_world.meta["world"]
    assert (w["version"], w["population"]) == (2, 2)


def test_speaker_does_not_change_when_population_grows(tmp_path):
    bigger = WorldPreset(**{**MINI.__dict__, "name": "mini2", "encoder_video": 3})
    make_world(tmp_path / "a", preset=MINI, seed=1, progress=False, workers=1)
    make_world(tmp_path / "b", preset=bigger, seed=1, progress=False, workers=1)
    a = next(Corpus(tmp_path / "a").clips(speaker="syn-t01"))
    b = next(Corpus(tmp_path / "b").clips(speaker="syn-t01"))
    assert np.array_equal(a.dirvec, b.dirvec)


def test_tiny_splits_mirror_the_paper(tiny_world):
    p = WORLD_PRESETS["tiny"]
    assert len(tiny_world.speakers(split="test", domain="mocap")) == 7
    assert len(tiny_world.speakers(split="test", domain="quest")) == 10
    prior = tiny_world.speakers(split="prior")
    assert len(prior) == p.prior_speakers and tiny_world.speakers(split="prior", domain="mocap") == prior
    enc = tiny_world.speakers(split="encoder")
    # encoder split mixes video identities with (short clips of) the prior speakers
    assert set(prior) <= set(enc) and len(tiny_world.speakers(split="encoder", domain="video")) == p.encoder_video
    assert not set(tiny_world.speakers(split="test")) & set(enc)
    # validation people: laid out like the test people, held out of every training split and of test
    assert len(tiny_world.speakers(split="val", domain="mocap")) == 7
    assert len(tiny_world.speakers(split="val", domain="quest")) == 5
    val = set(tiny_world.speakers(split="val"))
    assert not val & (set(enc) | set(prior) | set(tiny_world.speakers(split="test")))
    # test speakers have enough motion for enrollment plus disjoint evaluation windows
    for spk in tiny_world.speakers(split=["test", "val"]):
        frames = sum(c.n_frames for c in tiny_world.clips(speaker=spk))
        assert frames >= 3 * 144
    assert tiny_world.meta["world"]["speakers"]["syn-t01"]["voice"]["name"]


def test_motion_is_valid_and_in_ted_frame(tiny_world):
    for k, clip in enumerate(tiny_world.clips()):
        if k % 10:
            continue
        dv = np.asarray(clip.dirvec)
        assert np.isfinite(dv).all()
        assert np.allclose(np.linalg.norm(dv.reshape(len(dv), 42, 3), axis=-1), 1, atol=1e-4)
        skeleton.check_ted_frame(dv)
        assert abs(len(clip.audio) / 16000 - len(dv) / 15) < 0.1
        assert clip.words and clip.meta["text"]


def test_elbows_bend_the_anatomical_way():
    T = 50
    arm = np.zeros((T, 7))
    arm[:, 3] = np.linspace(0.05, 2.4, T)  # elbow flexion sweep with the arm hanging
    z5 = np.zeros((T, 5))
    dv = pose_dirvec(left_arm=arm, right_arm=arm, left_curl=z5, right_curl=z5,
                     left_spread=np.ones(T), right_spread=np.ones(T), head=np.zeros((T, 3)),
                     torso=np.zeros((T, 3))).reshape(T, 42, 3)
    fore_l, fore_r = dv[:, skeleton.BONE["left_elbow", "left_wrist"]], dv[:, skeleton.BONE["right_elbow", "right_wrist"]]
    assert (fore_l[1:, 2] < 0).all() and (fore_r[1:, 2] < 0).all()  # forearms swing forward (-z)
    assert np.allclose(fore_l[:, 0], -fore_r[:, 0])  # mirror-symmetric


def test_calibration(tiny_world):
    j = jerk_by_domain(tiny_world)
    assert j["video"] > 3 * j["quest"] and j["quest"] > j["mocap"]
    # calibrated on the validation people only (the test split is for the final evaluation)
    probe = identity_probe(tiny_world, split="val", domain="mocap")
    assert probe["chance"] == pytest.approx(1 / 7) and probe["speakers"] == 7
    assert 2.5 * probe["chance"] < probe["accuracy"] < 0.95  # identifiable, not trivially
    quest = identity_probe(tiny_world, split="val", domain="quest")
    assert 2.5 * quest["chance"] < quest["accuracy"] < probe["accuracy"] + 0.05
    assert energy_speed_correlation(tiny_world) > 0.1


def test_world_cli_errors(tmp_path, capsys):
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("x")
    assert main(["world", "make", "--out", str(tmp_path / "full")]) == 2
    assert main(["world", "make", "--out", str(tmp_path / "n"), "--preset", "huge"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all("error" in e for e in err)
    assert not (tmp_path / "n").exists()


def test_the_shipped_demo_world_holds_the_demo_worlds_test_people():
    """`cospeech demo` synthesises only the unseen people, and they are the full demo world's (any seed)."""
    from cospeech.data.world.build import clip_specs
    from cospeech.pipeline.settings import FULL

    for seed in (0, 3):
        people = [repr(c) for c in clip_specs(FULL.world, seed)]
        full = {repr(c) for c in clip_specs(WORLD_PRESETS["demo"], seed)}
        assert set(people) <= full
        assert {c.split for c in clip_specs(FULL.world, seed)} == {"test"} and len(people) == (7 + 10) * 3


def test_the_val_people_preset_draws_the_demo_worlds_val_people():
    """The operating point is chosen on other worlds' val people from ``VAL_PEOPLE`` worlds: they must be
    the very people of the full ``demo`` world of that seed, and nobody else."""
    import pickle

    from cospeech.data.world.build import population
    from cospeech.pipeline.settings import VAL_PEOPLE
    for seed in (1, 2):
        full = [(st, plan) for st, role, plan in population(WORLD_PRESETS["demo"], seed) if role == "val-mocap"]
        only = population(VAL_PEOPLE, seed)
        assert {role for _, role, _ in only} == {"val-mocap"} and len(only) == len(full) == 7
        # SpeakerStyle holds arrays: compare the pickled people, byte for byte
        assert pickle.dumps([(st, plan) for st, _, plan in only]) == pickle.dumps(full)


def test_the_demo_makes_other_worlds_val_people_once(tmp_path, capsys):
    """``demo --retrain`` chooses the operating point on the val people of worlds seed+k too: those
    worlds hold nobody else, are keyed by their seed, and are reused when the key matches."""
    from dataclasses import replace

    from cospeech.data.world.build import population
    from cospeech.pipeline.demo import val_worlds
    from cospeech.pipeline.settings import QUICK, VAL_PEOPLE
    s = replace(QUICK, tune_worlds=(1,))
    [(w, key)] = val_worlds(tmp_path, s, 4, quiet=True)
    c = Corpus(w)
    assert w == tmp_path / "world+1" and {e["split"] for e in c.select()} == {"val"}
    assert c.speakers(split="val", domain="mocap") == sorted(st.speaker for st, _, _ in population(VAL_PEOPLE, 5))
    assert len(c.speakers()) == 7
    stamp = (w / "corpus.json").stat().st_mtime_ns
    assert val_worlds(tmp_path, s, 4, quiet=True) == [(w, key)] and (w / "corpus.json").stat().st_mtime_ns == stamp
    assert "reusing" in capsys.readouterr().err
    first = next(c.clips()).dirvec
    [(_, other)] = val_worlds(tmp_path, s, 5, quiet=True)  # another seed: other people, another key
    assert other != key and not np.array_equal(next(Corpus(w).clips()).dirvec, first)
