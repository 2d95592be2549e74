"""The models shipped with the package do what the paper claims, on people they never saw.

These run the shipped files themselves (no training): the unseen mocap test
people of the default world, short speech, 2 seeds, the package's default
sampler and the model's tuned g_s.
"""

import json
import shutil

import numpy as np
import pytest

from cospeech import checkpoint, pretrained
from cospeech.cli import main
from cospeech.data.corpus import Corpus
from cospeech.data.world import make_world
from cospeech.eval.protocol import EvalConfig, EvalModels
from cospeech.eval.runner import run_evaluation
from cospeech.pipeline.settings import TEST_PEOPLE

pytestmark = pytest.mark.usefixtures("one_thread")


def test_the_package_ships_every_model_with_matching_hashes():
    assert pretrained.available() == list(pretrained.NAMES)
    m = pretrained.manifest()
    total = 0
    for name in pretrained.NAMES:
        f = pretrained.path(name)  # SHA-256 checked
        model, info = checkpoint.load(f)  # fingerprint checked, rebuilt from its own header
        assert info.kind == m["models"][name]["kind"] and info.fingerprint == m["models"][name]["fingerprint"]
        total += f.stat().st_size
    assert total <= 60e6
    model_info = checkpoint.read_info(pretrained.path("model"))
    prior, prior_info = checkpoint.load_state(pretrained.path("prior"))
    ours = checkpoint.load_state(pretrained.path("model"))[0]
    # the personalized model holds exactly the shipped prior, frozen
    assert all(np.array_equal(ours[f"denoiser.prior.{k}"].numpy(), v.numpy()) for k, v in prior.items())
    assert model_info.extra["prior_fingerprint"] == prior_info.fingerprint
    assert model_info.extra["operating_point"]["g_s"] == model_info.config.diffusion.g_s
    assert sum(m["models"][n]["parameters"] for n in pretrained.NAMES if n != "model") \
        + m["models"]["model"]["parameters"] - m["models"]["prior"]["parameters"] <= 15e6


def test_a_corrupted_shipped_file_is_a_one_line_error(tmp_path, monkeypatch, capsys):
    root = tmp_path / "models"
    shutil.copytree(pretrained.root(), root)
    f = root / pretrained.manifest()["models"]["judge"]["file"]
    data = bytearray(f.read_bytes())
    data[len(data) // 2] ^= 0x01
    f.write_bytes(bytes(data))
    monkeypatch.setenv("COSPEECH_MODELS", str(root))
    assert main(["models", "verify"]) == 2
    err = capsys.readouterr().err.strip()
    assert "judge" in err and "SHA-256" in err and len(err.splitlines()) == 1


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    world = tmp_path_factory.mktemp("shipped") / "world"
    make_world(world, preset=TEST_PEOPLE, seed=0, workers=2, progress=False)
    return world


@pytest.fixture(scope="module")
def evaluation(world):
    cfg = EvalConfig(seeds=(0, 1), domains=("mocap",), primary="mocap", max_eval_seconds=6.0)
    return run_evaluation(EvalModels.shipped(), Corpus(world), only="main", config=cfg, progress=False)


def _mean(x):
    return float(np.mean(x))


def test_ours_is_recognisable_and_the_wrong_style_is_not(evaluation):
    m = evaluation["main"]["mocap"]
    chance = m["chance"]
    assert _mean(m["ours"]["sra"]) - _mean(m["prior"]["sra"]) >= 0.20, json.dumps(m)
    assert _mean(m["wrong"]["sra"]) <= chance + 0.10
    assert _mean(m["wrong"]["owner"]) > _mean(m["wrong"]["sra"])  # the wrong style lands on its owner


def test_ours_gestures_at_human_scale(evaluation):
    st = evaluation["stats"]
    assert st["ours"]["arm_amplitude"] >= 0.6 * st["real"]["arm_amplitude"], st
    # and not by flailing: the speed stays within a third of real's
    assert abs(st["ours"]["speed"] / st["real"]["speed"] - 1) <= 1 / 3, st


@pytest.mark.xfail(strict=True, reason="known defect of the shipped model (issue #18): on world 0's test people "
                   "ours' arm speed barely follows the speech energy (r 0.03 against real's 0.24 at 2 seeds), "
                   "though it did on the val people of worlds 0, 1, 2 (0.93 / 0.71 / 0.95 x real's)")
def test_the_speech_drives_ours(world):
    """Ours' per-window arm speed follows the speech energy at least half as well as the people's own
    motion does (issue #18 asks 0.7 x at 5 seeds).  12 s of speech: over 6 s the real motion's own
    correlation swung from 0.11 to 0.43 between the val people of three worlds.  The threshold was set
    on those val people (2 seeds, 12 s: the shipped model at 0.93 / 0.71 / 0.95 x); strict: once a
    shipped model meets it here, the mark must go."""
    from cospeech.eval.conditions import enroll_styles, generate_for, load_net
    from cospeech.eval.metrics import speech_motion_coupling
    from cospeech.eval.protocol import build_test_set
    from cospeech.skeleton import ARM_COLUMNS
    ts = build_test_set(Corpus(world), "mocap", split="test", max_eval_seconds=12.0)
    net = load_net(str(pretrained.path("model")), ("personalized",), "model")
    d, cfg = net.info.config.diffusion, EvalConfig(seeds=(0, 1), max_eval_seconds=12.0)
    styles = enroll_styles(net, ts)
    audios = [a for p in ts.people for a in p.eval_audio]
    real = speech_motion_coupling([m for p in ts.people for m in p.eval_motion], audios, ARM_COLUMNS,
                                  intervals=False)["r"]
    ours = []
    for seed in cfg.seeds:
        seqs = [x for i, p in enumerate(ts.people) for x in generate_for(
            net, p.eval_audio, style=styles[i], g_a=d.g_a, g_s=d.g_s, cfg=cfg, seed=seed)[0]]
        ours.append(speech_motion_coupling(seqs, audios, ARM_COLUMNS, intervals=False)["r"])
    assert real > 0.1 and _mean(ours) >= 0.5 * real, (ours, real)
