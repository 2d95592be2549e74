"""``cospeech bench`` (cospeech.benchmark): result shape, settings, one-line errors, atomic JSON, quality section.

Timings are never compared with goals here (they depend on the machine
and its load); what is checked is that every measurement is there, is a
positive finite number, and is consistent with the others (RTF = 2 s /
median, counts recorded, the settings asked for were the ones run).
"""

import contextlib
import io
import json
import math
import subprocess
import sys

import numpy as np
import pytest
import torch

from cospeech import checkpoint
from cospeech.benchmark import RECIPES, BenchSettings, write_json
from cospeech.cli import main
from cospeech.config import build_config
from cospeech.errors import UserError

pytestmark = pytest.mark.usefixtures("one_thread")  # see conftest.one_thread

SMALL = ["denoiser.width=32", "denoiser.depth=1", "denoiser.heads=2", "style.hidden=32", "style.mid=16",
         "style.heads=2", "audio.channels=8"]


def _run(argv):
    """``main(argv)`` in process -> (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


def _positive(x):
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    path = tmp_path_factory.mktemp("bench") / "out.json"
    rc, out, err = _run(["bench", "--quick", "--threads", "1", "--json", str(path)])
    assert rc == 0, err
    return json.loads(path.read_text()), out, err


def test_quick_json_has_every_section_with_positive_finite_values(quick):
    r, _, _ = quick
    m = r["machine"]
    assert {"cpu", "cores", "threads", "torch", "python", "platform"} <= set(m)
    assert m["threads"] == 1 and m["cores"] >= 1 and m["torch"] == torch.__version__
    gen = r["generate"]
    assert {(g["size"], g["sampler"], g["steps"]) for g in gen} == {
        ("tiny", "ddpm", 500), ("tiny", "ddim", 5), ("tiny", "ddim", 10),
        ("tiny", "dpm_solver_pp", 5), ("tiny", "dpm_solver_pp", 10), ("tiny", "dpm_solver_pp_sde", 5),
        ("tiny", "dpm_solver_pp_sde", 10)}
    for g in gen:
        assert g["branches"] == 3  # style given: [ε0; ε1; ε2] in one forward
        assert _positive(g["median_s"]) and _positive(g["rtf"]) and g["min_s"] <= g["median_s"]
        assert g["rtf"] == pytest.approx(2.0 / g["median_s"], rel=1e-12)
        assert g["repeats"] == (1 if g["sampler"] == "ddpm" else 3)  # --quick: 3 windows, ddpm 1
    assert _positive(r["retarget_ms"]) and _positive(r["enroll_ms"])
    assert r["enroll_ms"] == r["enroll_ms_by_size"]["tiny"]
    train = {t["recipe"]: t for t in r["train"]}
    assert {"prior", "encoder", "refine", "fgd", "judge"} <= set(train)
    assert set(train) == set(RECIPES)
    for t in train.values():
        assert t["size"] == "tiny" and _positive(t["windows_per_s"]) and _positive(t["step_s"])
        assert t["batch"] == (12 if t["recipe"] == "lora" else 16)  # --quick batch; lora: 12 enrollment windows
        assert t["windows_per_s"] == pytest.approx(t["batch"] / t["step_s"], rel=1e-12)
        assert t["trainable"] > 0
    assert train["refine"]["trainable"] < sum(p.numel() for p in _tiny_personalized().parameters())
    assert r["quality"] == [] and any("quality not measured" in n for n in r["notes"])


def _tiny_personalized():
    from cospeech.config import preset
    from cospeech.models import build_personalized
    return build_personalized(preset("tiny"))


def test_quick_prints_a_table_and_one_progress_line_per_measurement(quick):
    r, out, err = quick
    assert "RTF" in out and "windows/s" in out and "quality not measured" in out
    for t in r["train"]:
        assert t["recipe"] in out
    lines = [ln for ln in err.splitlines() if ln.startswith("[bench]")]
    n = len(r["generate"]) + 1 + len(r["enroll_ms_by_size"]) + len(r["train"]) + 1  # + retarget, + "wrote"
    assert len(lines) == n and lines[-1].endswith("out.json")


def test_quick_fills_only_unset_settings():
    from cospeech.cli import build_parser
    from cospeech.cli.bench import settings_from_args

    args = build_parser().parse_args(["bench", "--quick", "--steps", "3", "--samplers", "ddim", "--repeats", "7"])
    s = settings_from_args(args)
    assert s.sizes == ("tiny",) and s.steps == (3,) and s.repeats == 7 and s.train_batch == 16
    assert s.settings == [("ddim", 3, "fp32", "eager")]
    full = settings_from_args(build_parser().parse_args(["bench", "--recipes", "none"]))
    assert full.sizes == ("paper", "tiny") and full.repeats == 20 and full.ddpm_repeats == 3 and full.recipes == ()
    # ddpm once (the fp32 reference); ddim, dpm_solver_pp and dpm_solver_pp_sde at 4 step counts in each precision
    assert full.settings[0] == ("ddpm", None, "fp32", "eager") and len(full.settings) == 1 + 3 * 4 * len(full.precisions)
    from cospeech.generation import bf16_supported
    assert full.precisions == (("fp32", "bf16") if bf16_supported() else ("fp32",))
    one = settings_from_args(build_parser().parse_args(["bench", "--precisions", "bf16", "--samplers", "ddpm,ddim",
                                                        "--steps", "5"]))
    assert one.settings == [("ddpm", None, "bf16", "eager"), ("ddim", 5, "bf16", "eager")]


@pytest.mark.parametrize("extra, message", [
    (["--samplers", "euler"], "unknown sampler 'euler'"),
    (["--precisions", "fp16"], "unknown precision 'fp16'"),
    (["--backends", "jit"], "unknown backend 'jit'"),
    (["--backends", "compile", "--warmup", "0"], "needs --warmup >= 1"),
    (["--steps", "0"], "--steps must be between 1 and 500"),
    (["--steps", "5,x"], "comma-separated integers"),
    (["--sizes", "huge"], "unknown size 'huge'"),
    (["--recipes", "prior,gan"], "unknown recipe 'gan'"),
    (["--repeats", "0"], "--repeats must be >= 1"),
    (["--quality-etas", "0,-1"], "--quality-etas must be distinct numbers >= 0"),
    (["--quality-etas", "1,1"], "--quality-etas must be distinct numbers >= 0"),
    (["--quality-etas", "a"], "comma-separated numbers"),
    (["--threads", "0"], "--threads must be >= 1"),
    (["--model", "."], "--model and --data go together"),
    (["--model", "no/such/dir", "--data", "."], "--model: no such run or models directory"),
    (["--model", ".", "--data", "no/such/corpus"], "--data: no such corpus directory"),
])
def test_bad_arguments_exit_2_with_one_line_and_leave_the_json_alone(tmp_path, extra, message):
    out = tmp_path / "out.json"
    out.write_text('{"old": true}')
    rc, stdout, err = _run(["bench", "--quick", "--json", str(out), *extra])
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("cospeech bench: error:") and message in lines[0]
    assert out.read_text() == '{"old": true}' and sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]
    assert stdout == ""


def test_not_a_models_dir_and_missing_output_dir(tmp_path):
    rc, _, err = _run(["bench", "--quick", "--model", str(tmp_path), "--data", str(tmp_path)])
    assert rc == 2 and "neither a models directory" in err and len(err.strip().splitlines()) == 1
    rc, _, err = _run(["bench", "--quick", "--json", str(tmp_path / "no" / "out.json")])
    assert rc == 2 and "output directory does not exist" in err


def test_cli_subprocess_exit_code_and_one_line():
    r = subprocess.run([sys.executable, "-m", "cospeech", "bench", "--quick", "--samplers", "ddpm,nope"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines() == [r.stderr.strip()] and "unknown sampler 'nope'" in r.stderr


def test_json_write_is_atomic(tmp_path, monkeypatch):
    import cospeech.benchmark.report as report

    out = tmp_path / "out.json"
    out.write_text("previous")

    def broken_dump(obj, f, **kw):
        f.write('{"machine": ')  # half a document, then the failure
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(report.json, "dump", broken_dump)
    with pytest.raises(RuntimeError, match="disk on fire"):
        write_json(out, {"x": 1.0})
    assert out.read_text() == "previous" and [p.name for p in tmp_path.iterdir()] == ["out.json"]
    monkeypatch.undo()
    write_json(out, {"x": float("nan"), "y": np.float32(2.5)})  # NaN -> null, numpy -> float
    assert json.loads(out.read_text()) == {"x": None, "y": 2.5}


def test_settings_validation_directly():
    with pytest.raises(UserError, match="listed twice"):
        BenchSettings(samplers=("ddim", "ddim"))
    with pytest.raises(UserError, match="quality-seconds"):
        BenchSettings(quality_seconds=1.0)
    with pytest.raises(UserError, match="train-batch"):
        BenchSettings(train_batch=1)
    assert BenchSettings().threads >= 1  # 0 = every core


# ---------------------------------------------------------------- quality (random-weight runs, tiny world)

@pytest.fixture(scope="module")
def quality_inputs(tmp_path_factory):
    from cospeech.data.world import WorldPreset, make_world
    from cospeech.models.motion_ae import build_motion_ae
    from cospeech.models.style_encoder import SpeakerClassifier, build_style_encoder
    from cospeech.models import build_personalized

    root = tmp_path_factory.mktemp("benchq")
    preset = WorldPreset(name="benchtest", encoder_video=2, encoder_clips=1, encoder_seconds=3.0, prior_speakers=2,
                         prior_clips=1, prior_seconds=3.0, test_mocap=1, test_quest=0, test_clips=2,
                         test_seconds=12.0, val_mocap=2, val_quest=0)
    make_world(root / "world", preset=preset, seed=3, workers=1, progress=False)
    cfg = build_config(overrides=SMALL)
    torch.manual_seed(0)
    runs = {"model": (build_personalized(cfg), "personalized", {}),
            "fgd": (build_motion_ae({"latent": 16, "enc_channels": [8, 8, 8], "dec_channels": [8, 8],
                                     "hidden": 32}), "fgd", None),
            "judge": (SpeakerClassifier(build_style_encoder(cfg.style), 4), "judge",
                      {"space": "human", "n_speakers": 4})}
    for name, (model, kind, extra) in runs.items():
        (root / "models" / name).mkdir(parents=True)
        extra = {"ae": model.arch()} if extra is None else extra
        checkpoint.save(root / "models" / name / "model.safetensors", model, kind=kind, cfg=cfg, extra=extra)
    return root / "models", root / "world"


def test_quality_section_compares_samplers_with_ddpm(quality_inputs, tmp_path):
    models, world = quality_inputs
    out = tmp_path / "q.json"
    rc, table, err = _run(["bench", "--quick", "--threads", "1", "--quiet", "--samplers", "ddim", "--steps", "2",
                           "--recipes", "fgd", "--model", str(models), "--data", str(world),
                           "--quality-seconds", "3", "--json", str(out)])
    assert rc == 0, err
    assert err == ""  # --quiet
    r = json.loads(out.read_text())
    q = r["quality"]
    assert [(x["sampler"], x["steps"], x["reference"]) for x in q] == [("ddpm", 500, True), ("ddim", 2, False)]
    assert q[0]["fgd_to_ddpm"] is None and q[1]["fgd_to_ddpm"] >= 0
    assert q[0]["windows"] == q[1]["windows"] > 0  # the same speech for every setting
    for x in q:  # SRA: the mean over seeds of hits / windows, so SRA · windows · seeds is a whole number
        hits = x["sra"] * x["windows"] * x["seeds"]
        assert x["fgd"] >= 0 and abs(hits - round(hits)) < 1e-6 and _positive(x["speed"]), x
        assert x["beat"] > 0  # motion beats and speech onsets were found (the score is 0 when either is missing)
        assert _positive(x["s_per_window"]) and _positive(x["amplitude"]) and _positive(x["arm_amplitude"])
    assert q[0]["bar"] is None and set(q[1]["bar"]) == {"fgd_ratio", "sra_points", "speed_ratio", "amplitude_ratio",
                                                                 "passes"}
    assert q[1]["bar"]["speed_ratio"] == pytest.approx(q[1]["speed"] / q[0]["speed"])
    passing = [{"sampler": "ddim", "steps": 2, "precision": "fp32"}] if q[1]["bar"]["passes"] else []
    assert r["quality_bar"]["passing"] == passing
    real = r["quality_real"]
    ceiling = real["sra"] * q[0]["windows"]  # the real windows of the same speech, judged once
    assert real["speakers"] == 2 and real["chance"] == 0.5 and abs(ceiling - round(ceiling)) < 1e-6
    assert _positive(real["amplitude"]) and _positive(real["arm_amplitude"])
    # the real row is the validation people's real evaluation motion: its jitter, recomputed
    from cospeech.data import Corpus
    from cospeech.eval.metrics import jitter_share
    from cospeech.eval.protocol import build_test_set
    people = build_test_set(Corpus(world), "mocap", split="val", max_eval_seconds=3.0).people
    assert [p.name for p in people][0] == real["trace_speaker"]
    want = np.mean([jitter_share(x) for p in people for x in p.eval_motion])
    assert real["jitter"] == pytest.approx(float(want), rel=1e-9, abs=1e-12)
    # the forearm traces: the same first segment for every setting (3 s of speech: 45 frames), unit-length
    # sub-vectors of unit dirvecs
    shapes = {np.asarray(x["trace"]).shape for x in [real, *q]}
    assert shapes == {(45, 3)} and real["trace_speaker"]
    for x in [real, *q]:
        np.testing.assert_allclose(np.linalg.norm(np.asarray(x["trace"]), axis=1), 1.0, atol=1e-3)
    assert q[0]["trace"] != q[1]["trace"]
    # denoiser fidelity: prior and ours at every probed t; the zero-initialised adapter is the prior exactly
    den = r["denoiser"]
    assert {d["model"] for d in den} == {"prior", "ours"} and len(den) == 2 * 9
    for a, b in zip(den[0::2], den[1::2]):
        assert a["t"] == b["t"] and (a["model"], b["model"]) == ("prior", "ours")
        assert {k: v for k, v in a.items() if k != "model"} == {k: v for k, v in b.items() if k != "model"}
        assert _positive(a["x0_rel_mse"]) and a["speed_ratio"] >= 0 and a["windows"] > 0
    assert [t["recipe"] for t in r["train"]] == ["fgd"]
    assert "FGD to DDPM" in table and "real motion" in table and "bar vs DDPM-500" in table
    assert "Denoiser fidelity" in table


def test_quality_etas_score_each_ddim_setting_once_per_eta(quality_inputs, tmp_path):
    models, world = quality_inputs
    out = tmp_path / "q.json"
    rc, table, err = _run(["bench", "--quick", "--threads", "1", "--quiet", "--samplers", "ddim,dpm_solver_pp",
                           "--steps", "2", "--recipes", "none", "--model", str(models), "--data", str(world),
                           "--quality-seconds", "3", "--quality-etas", "0,1", "--json", str(out)])
    assert rc == 0, err
    q = json.loads(out.read_text())["quality"]
    assert [(x["sampler"], x["steps"], x["eta"]) for x in q] == [
        ("ddpm", 500, 0.0), ("ddim", 2, 0.0), ("ddim", 2, 1.0), ("dpm_solver_pp", 2, 0.0)]
    assert q[1]["fgd_to_ddpm"] != q[2]["fgd_to_ddpm"]  # η = 1 draws fresh noise at every step
    assert "ddim-2 η=1" in err or "η" in table


def test_report_dir_has_tables_and_figures_for_both_precisions(quality_inputs, tmp_path):
    from PIL import Image

    models, world = quality_inputs
    rep = tmp_path / "rep"
    rc, table, err = _run(["bench", "--quick", "--threads", "1", "--quiet", "--samplers", "ddpm,ddim", "--steps",
                           "2,3", "--precisions", "fp32,bf16", "--recipes", "none", "--model", str(models),
                           "--data", str(world), "--quality-seconds", "3", "--report", str(rep)])
    assert rc == 0, err
    assert sorted(p.name for p in rep.iterdir()) == ["bench.json", "bench.md", "figures"]
    r = json.loads((rep / "bench.json").read_text())
    assert [(q["sampler"], q["steps"], q["precision"]) for q in r["quality"]] == [
        ("ddpm", 500, "fp32"), ("ddim", 2, "fp32"), ("ddim", 3, "fp32"), ("ddim", 2, "bf16"), ("ddim", 3, "bf16")]
    assert {(g["sampler"], g["steps"], g["precision"]) for g in r["generate"]} == {
        ("ddpm", 500, "fp32"), ("ddim", 2, "fp32"), ("ddim", 3, "fp32"), ("ddim", 2, "bf16"), ("ddim", 3, "bf16")}
    md = (rep / "bench.md").read_text()
    assert "## Quality vs sampler steps" in md and "figures/quality.png" in md and "figures/latency.png" in md
    assert md.count("| ddim | 3 | bf16 |") == 1 and md.count("| ddim | 3 | 0 | bf16 |") == 1  # latency, quality
    assert "## Denoiser fidelity" in md and "figures/denoiser.png" in md and "figures/traces.png" in md
    from cospeech.benchmark.figures import trace_rows
    assert [label for label, _ in trace_rows(r)] == ["ddpm-500", "ddim-2"]  # fp32, the fewest steps
    for name in ("latency.png", "quality.png", "denoiser.png", "traces.png"):
        with Image.open(rep / "figures" / name) as im:
            assert im.size[0] > 400 and im.size[1] > 200
    # a second run into the same directory replaces the artefacts and keeps other files
    (rep / "keep.txt").write_text("x")
    rc, _, err = _run(["bench", "--quick", "--threads", "1", "--quiet", "--samplers", "ddim", "--steps", "2",
                       "--recipes", "none", "--report", str(rep)])
    assert rc == 0, err
    assert (rep / "keep.txt").exists() and not (rep / "figures" / "quality.png").exists()
    assert json.loads((rep / "bench.json").read_text())["quality"] == []


def test_compile_backend_rows(tmp_path):
    out = tmp_path / "c.json"
    rc, table, err = _run(["bench", "--quick", "--threads", "1", "--quiet", "--samplers", "ddim", "--steps", "2",
                           "--backends", "eager,compile", "--recipes", "none", "--json", str(out)])
    assert rc == 0, err
    rows = json.loads(out.read_text())["generate"]
    assert [(g["steps"], g["backend"]) for g in rows] == [(2, "eager"), (2, "compile")]
    assert all(_positive(g["median_s"]) for g in rows) and "compile" in table


def test_report_into_a_file_is_one_line_exit_2(tmp_path):
    f = tmp_path / "f"
    f.write_text("x")
    rc, out, err = _run(["bench", "--quick", "--report", str(f)])
    assert rc == 2 and out == "" and len(err.strip().splitlines()) == 1 and "--report" in err
    rc, _, err = _run(["bench", "--quick", "--report", str(tmp_path / "no" / "dir")])
    assert rc == 2 and "--report" in err


def test_quality_run_dir_finds_its_scorers_beside_it(quality_inputs, tmp_path):
    import shutil

    from cospeech.benchmark.quality import resolve_models

    models, _ = quality_inputs
    m = resolve_models(models / "model")
    assert m.model == models / "model" and m.fgd == models / "fgd" and m.judge == models / "judge"
    shutil.copytree(models / "model", tmp_path / "alone" / "model")
    with pytest.raises(UserError, match="no fgd/, judge/ run found"):
        resolve_models(tmp_path / "alone")
    with pytest.raises(UserError, match="no fgd/, judge/ run found"):
        resolve_models(tmp_path / "alone" / "model")


def test_busy_machine_note():
    from cospeech.benchmark.suite import _busy_note

    assert _busy_note({"load_avg": 0.1, "cores": 2, "threads": 2}) is None
    assert _busy_note({"load_avg": None, "cores": 2, "threads": 2}) is None
    note = _busy_note({"load_avg": 2.0, "cores": 2, "threads": 2})
    assert note is not None and "load 2 on 2 cores" in note and "--threads 1" in note
    one = _busy_note({"load_avg": 2.0, "cores": 2, "threads": 1})
    assert one is not None and "--threads 1" not in one


def test_trace_rows_pick_ddpm_and_the_default_ddim_steps_per_eta(tmp_path):
    from cospeech.benchmark.figures import trace_figure, trace_rows
    tr = [[0.0, 1.0, 0.0]] * 5

    def row(sampler, steps, eta=0.0, precision="fp32"):
        return {"sampler": sampler, "steps": steps, "eta": eta, "precision": precision, "trace": tr}

    rows = [row("ddpm", 500), row("ddim", 10), row("ddim", 15), row("ddim", 15, 1.0), row("ddim", 15, 1.0, "bf16"),
            row("dpm_solver_pp", 15)]
    result = {"quality": rows, "quality_real": {"trace": tr, "trace_speaker": "syn-t01"}}
    assert [label for label, _ in trace_rows(result)] == ["ddpm-500", "ddim-15", "ddim-15 η=1"]
    assert trace_figure(result, tmp_path / "t.png") and (tmp_path / "t.png").stat().st_size > 1000
    assert not trace_figure({"quality": rows, "quality_real": {}}, tmp_path / "none.png")
    assert trace_rows({"quality": [row("ddpm", 500), row("ddim", 4), row("ddim", 8)]})[1][0] == "ddim-4"
