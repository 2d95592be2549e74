"""End to end: `cospeech demo --quick` runs every stage and leaves a usable layout.

This is the CI's guard that world -> training -> enrollment -> generation ->
robot -> evaluation -> report keeps working (a few minutes on 2 cores).
"""

import json

import numpy as np
import pytest

from cospeech.cli import main
from test_eval_report import check_window_counts


@pytest.mark.slow
def test_demo_quick_end_to_end(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--quiet", "--out", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out)
    for name in ("metrics.json", "report.md", "report.html"):
        assert (out / name).is_file()
    assert list((out / "figures").glob("*.png"))
    assert (out / "videos" / f"{summary['videos']['speaker']}_grid.mp4").stat().st_size > 10_000
    assert (out / "videos" / f"{summary['videos']['speaker']}_robot.mp4").stat().st_size > 10_000
    styles = sorted((out / "styles").glob("*.style.npz"))
    assert len(styles) == 6  # every unseen test speaker of the quick world
    m = json.loads((out / "metrics.json").read_text())
    for dom in ("mocap", "quest"):
        main_d = m["main"][dom]
        assert set(main_d) >= {"chance", "ceiling", "prior", "wrong", "ours"}
        for cond in ("prior", "wrong", "ours"):
            assert len(main_d[cond]["sra"]) == 2
    check_window_counts(m)  # every SRA / owner rate is a whole number of the judged windows over their number
    assert set(m["sweep"]["mocap"]) == {"4", "5", "6", "7"} and "ours" in m["robot"] and "tts" in m["main"]
    # OUT/model is OUT/refined with g_s chosen by the rule on the world's validation people
    from cospeech import checkpoint as ckpt
    from cospeech.data.corpus import Corpus
    from cospeech.eval.operating_point import choose
    tuned, refined = ckpt.read_info(out / "model"), ckpt.read_info(out / "refined")
    op = json.loads((out / "model" / "guidance.json").read_text())
    assert tuned.fingerprint == refined.fingerprint and tuned.config.diffusion.g_s == op["g_s"] == choose(op["curve"])
    assert refined.extra["val_speakers"] == []
    assert op["speakers"] == Corpus(out / "world").speakers(split="val", domain="mocap") and len(op["speakers"]) == 3
    assert set(op["curve"]["points"]) == {"2", "6"} and m["config"]["g_s"] == op["g_s"]
    assert m["demo"]["operating_point"]["g_s"] == op["g_s"] == m["config"]["operating_point"]["g_s"]
    assert (out / "model" / "guidance.png").is_file() and "## Operating point" in (out / "report.md").read_text()
    # OUT/model is a run that enroll and generate accept as is
    style = tmp_path / "x.style.npz"
    clip = out / "videos" / f"{summary['videos']['speaker']}_real.npz"
    long = np.concatenate([np.load(clip)["dirvec"]] * 3)
    from cospeech.io import save_motion
    save_motion(tmp_path / "long.npz", long)
    assert main(["enroll", str(tmp_path / "long.npz"), "--model", str(out / "model"), "--out", str(style)]) == 0
    assert main(["generate", "--text", "Hello there.", "--style", str(style), "--model", str(out / "model"),
                 "--out", str(tmp_path / "g.npz"), "--sampler", "ddim", "--steps", "2", "--quiet"]) == 0
    # a second run reuses the world and every trained model (content-keyed cache)
    from cospeech.pipeline.demo import build_world, train_models
    from cospeech.pipeline.settings import QUICK
    capsys.readouterr()
    world, key = build_world(out, QUICK, 0, quiet=True)
    train_models(out, world, key, QUICK, quiet=True)
    err = capsys.readouterr().err
    assert "reusing the world" in err and err.count(": cached") == 7
    # --ablations: the same cached models plus the encoder-selection and ablation runs and tables
    assert main(["demo", "--quick", "--quiet", "--ablations", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert err.count(": cached") == 7 and "[2b/5]" in err
    for run in ("encoders/tcn", "encoders/gru", "ablation/frozen_ce", "ablation/det_scratch", "ablation/vae_scratch"):
        assert (out / run / "model.safetensors").is_file(), run
    assert len(list((out / "ablation" / "lora").glob("*/model.safetensors"))) == 3  # one per mocap test speaker
    m = json.loads((out / "metrics.json").read_text())
    assert set(m["encoders"]) == {"tcn", "gru", "attention"}
    assert set(m["ablation"]) == {"frozen_ce", "vae_scratch", "det_scratch", "ours", "lora"}
    assert m["demo"]["ablations"] is True and m["demo"]["ablation_training_s"] > 0
    report = (out / "report.md").read_text()
    assert "Per-user LoRA" in report and "main" in m
