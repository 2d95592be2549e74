"""``cospeech evaluate``: a run through the CLI, --models-dir, and one-line errors (exit 2) for bad input."""

import json

import numpy as np
import pytest

from test_eval_report import check_shape, check_window_counts
from test_eval_smoke import runs, world  # noqa: F401  (module fixtures)

pytestmark = pytest.mark.usefixtures("one_thread")  # see conftest.one_thread

FAST = ["--seeds", "2", "--steps", "2", "--max-eval-seconds", "3", "--sweep", "6", "--quiet"]


def cli(argv, monkeypatch):
    import cospeech.cli as c
    monkeypatch.setattr(c, "COMMANDS", ("evaluate",))
    return c.main(argv)


def test_evaluate_writes_the_report(world, runs, tmp_path, monkeypatch, capsys):
    out = tmp_path / "report"
    rc = cli(["evaluate", "--models-dir", str(runs), "--judge", str(runs / "judge"), "--data", str(world),
              "--out", str(out), "--only", "main,sweep,robot", *FAST], monkeypatch)
    assert rc == 0
    m = json.loads((out / "metrics.json").read_text())
    shape = {"main": {d: {"chance": "number", "ceiling": {"sra": "list"}, "prior": {"sra": "list", "fgd": "list"},
                          "wrong": {"sra": "list", "owner": "list", "fgd": "list"},
                          "ours": {"sra": "list", "fgd": "list"}} for d in ("mocap", "quest")},
             "robot": {"chance": "number", "ceiling": {"sra": "list"}, "prior": {"sra": "list"},
                       "wrong": {"sra": "list", "owner": "list"}, "ours": {"sra": "list"}},
             "sweep": {d: {"6": {"sra": "list", "fgd": "list"}} for d in ("mocap", "quest")},
             "stats": {k: {"speed": "number", "jerk": "number"} for k in ("real", "prior", "ours")},
             "config": dict, "version": str}
    check_shape(m, shape, seeds=2)
    assert m["config"]["sections"] == ["main", "sweep", "robot"] and m["config"]["sampler"] == "dpm_solver_pp_sde"
    assert m["config"]["eta"] == 0.0  # the default sampler: SDE-DPM-Solver++ (no DDIM eta)
    check_window_counts(m)  # every SRA / owner rate is a count of the judged windows
    # the real row is the real evaluation speech of the primary test people: its jitter, recomputed from the corpus
    from cospeech.data import Corpus
    from cospeech.eval.metrics import jitter_share
    corpus = Corpus(world)
    spans = [s for p in m["test_sets"][m["config"]["primary"]].values() for s in p["evaluation"]]
    real = [jitter_share(np.asarray(corpus.clip(cid).dirvec[a:b])) for cid, a, b in spans]
    assert m["stats"]["real"]["jitter"] == pytest.approx(float(np.mean(real)), rel=1e-9, abs=1e-12)
    assert (out / "report.html").is_file() and (out / "figures" / "sweep.png").is_file()
    printed = capsys.readouterr().out
    assert "report.html" in printed and "mocap ours" in printed


@pytest.mark.parametrize("extra, message", [
    (["--seeds", "0"], "--seeds"),
    (["--steps", "0"], "--steps"),
    (["--eta", "-0.5"], "--eta"),
    (["--sampler", "dpm_solver_pp", "--eta", "1"], "goes with the ddim sampler"),
    (["--only", "main,plots"], "unknown section"),
    (["--ablation", "frozen_ce"], "NAME=RUN"),
    (["--ablation", "frozen_ce=/no/such/run"], "no such run"),
    (["--encoders", "tcn=/no/such/run"], "no such run"),
    (["--sweep", "4,x"], "--sweep"),
    (["--max-eval-seconds", "0.5"], "max_eval_seconds"),
    (["--primary", "video"], "primary"),
])
def test_bad_inputs_exit_2_with_one_line(world, runs, tmp_path, monkeypatch, capsys, extra, message):
    rc = cli(["evaluate", "--models-dir", str(runs), "--data", str(world), "--out", str(tmp_path / "r"),
              "--quiet", *extra], monkeypatch)
    err = capsys.readouterr().err
    assert rc == 2 and message in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "r").exists()


def test_missing_models_and_bad_paths_exit_2(world, runs, tmp_path, monkeypatch, capsys):
    base = ["evaluate", "--data", str(world), "--quiet"]
    cases = [
        (["--model", str(runs / "model"), "--fgd", str(runs / "fgd"), "--out", str(tmp_path / "a")],
         "--judge"),  # main needs a judge
        (["--model", str(runs / "prior"), "--judge", str(runs / "judge"), "--fgd", str(runs / "fgd"),
          "--only", "main", "--out", str(tmp_path / "b")], "personalized"),  # a prior is not ours
        (["--models-dir", str(runs), "--only", "main", "--out", str(tmp_path / "no" / "such")], "does not exist"),
        (["--models-dir", str(runs), "--data", str(tmp_path / "nocorpus"), "--out", str(tmp_path / "c")], "corpus"),
        (["--models-dir", str(tmp_path / "nodir"), "--out", str(tmp_path / "d")], "models directory"),
        (["--model", str(tmp_path / "nothing"), "--out", str(tmp_path / "e")], "no such run"),
    ]
    (tmp_path / "file").write_text("x")
    cases.append((["--models-dir", str(runs), "--out", str(tmp_path / "file")], "not a directory"))
    for extra, message in cases:
        rc = cli(base + extra, monkeypatch)
        err = capsys.readouterr().err
        assert rc == 2 and message in err and len(err.strip().splitlines()) == 1, (extra, err)


def test_argparse_errors_exit_2(monkeypatch, capsys):
    with pytest.raises(SystemExit) as e:
        cli(["evaluate", "--data", "x", "--out", "y", "--sampler", "euler"], monkeypatch)
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        cli(["evaluate", "--out", "y"], monkeypatch)  # --data is required
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        cli(["evaluate", "--help"], monkeypatch)
    assert e.value.code == 0 and "--models-dir" in capsys.readouterr().out
