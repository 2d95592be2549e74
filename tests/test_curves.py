"""Learning curves: training snapshots, the speech-motion coupling metric, the validation bench."""

import json

import numpy as np
import pytest

import cospeech.cli
from cospeech import checkpoint
from cospeech.benchmark.curves import ValidationBench, learning_curve, plot_curves, snapshots, step_hours
from cospeech.data.world import WorldPreset, make_world
from cospeech.errors import UserError
from cospeech.eval.metrics import speech_motion_coupling

TINY = ["denoiser.width=32", "denoiser.depth=1", "denoiser.heads=2", "denoiser.ff_mult=2", "audio.channels=8",
        "audio.out_dim=8", "train.batch_size=8"]
SETS = [a for s in TINY for a in ("--set", s)]
WORLD = WorldPreset(name="curves", encoder_video=1, encoder_clips=1, encoder_seconds=4.0, prior_speakers=2,
                    prior_clips=1, prior_seconds=8.0, test_mocap=1, test_quest=0, test_clips=2, test_seconds=12.0,
                    val_mocap=2, val_quest=0)

pytestmark = pytest.mark.usefixtures("one_thread")


def _speech(seconds, on):
    """A 16 kHz tone of constant loudness where ``on(t)`` (t in s) is true, silence elsewhere."""
    t = np.arange(int(seconds * 16000)) / 16000
    return (0.3 * np.sin(2 * np.pi * 200 * t) * np.array([on(x) for x in t])).astype(np.float32)


def test_coupling_golden_cases():
    seconds, fps = 12, 15
    on = lambda s: int(s) % 2 == 0  # noqa: E731  speech in even seconds
    audio = _speech(seconds, on)
    frames = np.arange(seconds * fps)
    moving = np.array([on(f / fps) for f in frames], float)
    # a motion that moves only while speaking (1 unit per frame), still in every pause
    x = np.cumsum(moving)[:, None] * np.array([[1.0, 0.0]])
    c = speech_motion_coupling([x], [audio])
    assert c["r"] == pytest.approx(1.0, abs=1e-6) and c["pause_ratio"] == 0.0
    assert c["windows"] == 12 and c["pause_windows"] == 6 and c["speech_speed"] == pytest.approx(1.0)
    # constant speed whatever is said: no correlation (zero variance -> 0), pauses move like speech
    y = frames[:, None] * np.array([[0.5, 0.0]])
    c = speech_motion_coupling([y], [audio])
    assert c["r"] == 0.0 and c["pause_ratio"] == pytest.approx(1.0)
    # moving in the pauses only: perfectly anti-correlated
    z = np.cumsum(1 - moving)[:, None] * np.array([[1.0, 0.0]])
    assert speech_motion_coupling([z], [audio])["r"] == pytest.approx(-1.0, abs=1e-6)
    # columns select coordinates: the speech-driven one alone
    both = np.concatenate([x[:, :1], y[:, :1]], axis=1)
    assert speech_motion_coupling([both], [audio], columns=[0])["r"] == pytest.approx(1.0, abs=1e-6)
    # the interval resamples whole sequences: none for one sequence, a point for identical ones, and it
    # covers r and widens when the sequences disagree
    assert np.isnan(c["r_ci95"]).all()
    lo, hi = speech_motion_coupling([x, x, x], [audio] * 3)["r_ci95"]
    assert lo == pytest.approx(1.0, abs=1e-6) and hi == pytest.approx(1.0, abs=1e-6)
    rng = np.random.default_rng(3)
    noisy = [x + np.cumsum(rng.normal(0, s, x.shape), axis=0) for s in (0.2, 0.6, 1.0, 1.4)]
    c = speech_motion_coupling(noisy, [audio] * 4)
    # without the intervals: the same point estimates, no bootstrap
    bare = speech_motion_coupling(noisy, [audio] * 4, intervals=False)
    assert {k: bare[k] for k in ("r", "r_within", "pause_ratio")} == {k: c[k] for k in ("r", "r_within", "pause_ratio")}
    assert np.isnan(bare["r_ci95"]).all() and np.isnan(bare["r_within_ci95"]).all()
    lo, hi = c["r_ci95"]
    assert lo <= c["r"] <= hi and hi - lo > 0.05
    assert c["r_ci95"] == speech_motion_coupling(noisy, [audio] * 4)["r_ci95"]  # a fixed generator


def test_within_person_r_removes_the_between_person_part():
    """Two people: A speaks louder and moves more than B, so the pooled r is high; yet each moves LESS
    when they speak more, so the within-person r is exactly -1."""
    seconds, fps = 12, 15
    t = np.arange(seconds * 16000) / 16000
    frames = np.arange(seconds * fps)

    def person(loud, quiet, fast, slow):  # level / speed in even and odd seconds
        level = np.where(t.astype(int) % 2 == 0, loud, quiet)
        audio = (level * np.sin(2 * np.pi * 200 * t)).astype(np.float32)
        speed = np.where((frames // fps) % 2 == 0, slow, fast)  # slow while louder
        return np.cumsum(speed)[:, None] * np.array([[1.0, 0.0]]), audio

    (xa, aa), (xb, ab) = person(0.3, 0.2, 2.0, 1.5), person(0.1, 0.05, 0.5, 0.2)
    c = speech_motion_coupling([xa, xb], [aa, ab])
    assert c["r"] > 0.7 and c["r_within"] == pytest.approx(-1.0, abs=1e-6)
    lo, hi = c["r_within_ci95"]
    assert lo == pytest.approx(-1.0, abs=1e-6) and hi == pytest.approx(-1.0, abs=1e-6)
    # a person whose speed never changes tells nothing about following the speech: left out
    still = frames[:, None] * np.array([[0.5, 0.0]])
    assert speech_motion_coupling([xa, still], [aa, ab])["r_within"] == pytest.approx(-1.0, abs=1e-6)
    assert np.isnan(speech_motion_coupling([still], [ab])["r_within"])


@pytest.mark.parametrize("seqs, audios, msg", [
    ([np.zeros((30, 2))], [], "as many speech segments"),
    ([np.zeros(30)], [np.zeros(32000)], r"\(T, D\)"),
    ([np.zeros((20, 2))], [np.zeros(22000)], ">= 3 windows"),
])
def test_coupling_errors(seqs, audios, msg):
    with pytest.raises(UserError, match=msg):
        speech_motion_coupling(seqs, audios)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("curves")
    make_world(root / "world", preset=WORLD, seed=5, workers=1, progress=False)
    out = root / "prior"
    assert cospeech.cli.main(["train", "prior", "--data", str(root / "world"), "--out", str(out), *SETS,
                              "--epochs", "100", "--max-steps", "6", "--snapshot-every", "2", "--log-every", "1",
                              "--quiet"]) == 0
    return root


def test_snapshots_are_kept_every_n_steps(run):
    snaps = snapshots(run / "prior")
    assert [s for s, _ in snaps] == [2, 4, 6]
    assert [p.name for _, p in snaps[:2]] == ["step_0000002.safetensors", "step_0000004.safetensors"]
    # the last snapshot is the final model (same weights), and each records its step
    last, final = checkpoint.read_info(snaps[-1][1]), checkpoint.read_info(run / "prior")
    assert last.fingerprint == final.fingerprint and checkpoint.read_info(snaps[0][1]).state["step"] == 2
    assert checkpoint.read_info(snaps[0][1]).fingerprint != final.fingerprint
    hours = step_hours(run / "prior")
    assert sorted(hours) == [1, 2, 3, 4, 5, 6] and hours[6] >= hours[1] > 0
    with pytest.raises(UserError, match="no snapshots"):
        snapshots(run / "world")


def test_snapshot_every_must_be_non_negative(run, capsys):
    rc = cospeech.cli.main(["train", "prior", "--data", str(run / "world"), "--out", str(run / "x"), *SETS,
                            "--snapshot-every", "-1", "--quiet"])
    assert rc == 2 and "--snapshot-every" in capsys.readouterr().err and not (run / "x").exists()


def test_learning_curve_scores_the_validation_people_only(run, tmp_path, splits_read):
    bench = ValidationBench.build(run / "world", seconds=4.0)
    assert [p.name for p in bench.test_set.people] == ["syn-h01", "syn-h02"]
    rows = learning_curve(run / "prior", bench)
    assert set(splits_read) == {"val"}  # never the test split (nor the training splits)
    assert [r["step"] for r in rows] == [2, 4, 6] and all(r["kind"] == "prior" and r["g_s"] == 0 for r in rows)
    for r in rows:
        assert np.isfinite(r["val_loss"]) and r["arm_amplitude"] > 0
        assert r["arm_amplitude_ratio"] == pytest.approx(r["arm_amplitude"] / bench.real["arm_amplitude"])
        assert r["speed_ratio"] == pytest.approx(r["speed"] / bench.real["speed"])
    # the loss draw is fixed: the same snapshot scores the same loss twice; snapshots differ
    again = learning_curve(run / "prior", bench)
    assert [r["val_loss"] for r in again] == [r["val_loss"] for r in rows]
    assert len({r["val_loss"] for r in rows}) == 3
    # --ga: every row at that audio guidance (which changes the motion, not the loss)
    loud = learning_curve(run / "prior", bench, g_a=4.0)
    assert [r["g_a"] for r in loud] == [4.0] * 3 and [r["g_a"] for r in rows] == [1.15] * 3
    assert [r["val_loss"] for r in loud] == [r["val_loss"] for r in rows]  # the loss does not depend on g_a
    assert all(a["speed"] != b["speed"] for a, b in zip(loud, rows))
    png = plot_curves({"prior": rows}, bench.real, tmp_path / "c.png")
    assert png.stat().st_size > 5000
    json.dumps(rows)  # JSON-able
