"""DDP: `torchrun --nproc_per_node 2` on CPU (gloo) trains the prior with ranks kept in sync."""

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from cospeech import checkpoint
from cospeech.data import CorpusWriter
from cospeech.training import read_scalars

TINY = ["denoiser.width=32", "denoiser.depth=1", "denoiser.heads=2", "denoiser.ff_mult=2",
        "audio.channels=8", "audio.out_dim=8", "train.batch_size=8", "train.epochs=2"]

WORKER = textwrap.dedent("""
    import faulthandler, os, sys
    faulthandler.dump_traceback_later(120, exit=True)  # a hung collective must not outlive the test
    import torch
    import torch.distributed as dist
    from cospeech.config import build_config
    from cospeech.training import train
    from cospeech.training.recipes.prior import prior_recipe
    corpus, out, *overrides = sys.argv[1:]
    cfg = build_config(preset_name="tiny", overrides=overrides)
    rank = int(os.environ["RANK"])

    def run(name, **kw):
        recipe = prior_recipe(cfg, corpus)
        res = train(recipe, cfg=cfg, run_dir=f"{out}/{name}", device="cpu", progress=False, log_every=1, **kw)
        return recipe.model.state_dict(), res

    # a plain torchrun launch: train() joins the process group itself ...
    assert not dist.is_initialized()
    model, res = run("run")
    torch.save({"model": model, "steps": res.steps, "world": os.environ["WORLD_SIZE"],
                "path": None if res.model_path is None else str(res.model_path)}, f"{out}/rank{rank}.pt")
    # ... and later calls reuse it: stop mid-epoch at step 3, resume, compare with the first run
    run("resumed", max_steps=3)
    model2, res2 = run("resumed", resume=True)
    torch.save({"model": model2, "steps": res2.steps, "now": res2.steps_this_call}, f"{out}/resumed{rank}.pt")
""")


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    path = tmp_path_factory.mktemp("ddp") / "corpus"
    rng = np.random.default_rng(0)
    with CorpusWriter(path) as w:
        for k in range(2):  # 2 clips x 90 frames = 2 x 6 windows
            v = rng.normal(size=(90, 42, 3))
            w.add(speaker=f"s{k}", domain="mocap", split="prior",
                  dirvec=(v / np.linalg.norm(v, axis=-1, keepdims=True)).reshape(90, 126).astype(np.float32),
                  audio=(0.1 * rng.normal(size=96000)).astype(np.float32))
    return path


def test_torchrun_two_processes_stay_in_sync(corpus, tmp_path):
    script = tmp_path / "worker.py"
    script.write_text(WORKER)
    torchrun = Path(sys.executable).with_name("torchrun")
    cmd = [str(torchrun), "--standalone", "--nnodes", "1", "--nproc_per_node", "2", str(script),
           str(corpus), str(tmp_path), *TINY]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=180)
    finally:  # never leave workers behind (a hung collective would keep them alive)
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 0, out
    r0, r1 = (torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in (0, 1))
    assert r0["world"] == r1["world"] == "2"
    # 12 windows, global batch 8 = 4 per rank, 6 windows per rank -> 2 steps per epoch, 4 in all
    assert r0["steps"] == r1["steps"] == 4
    for k, v in r0["model"].items():
        assert torch.equal(v, r1["model"][k]), k
    assert r0["path"] is not None and r1["path"] is None  # only rank 0 writes
    model, _ = checkpoint.load(tmp_path / "run")
    for k, v in model.state_dict().items():
        assert torch.equal(v, r0["model"][k]), k
    assert [r["step"] for r in read_scalars(tmp_path / "run")] == [1, 2, 3, 4]
    state = torch.load(tmp_path / "run" / "state.pt", weights_only=True)
    assert state["world_size"] == 2 and len(state["rng"]) == 2  # every rank's RNG, for exact resume
    assert not torch.equal(state["rng"][0]["loss"], state["rng"][1]["loss"])  # ranks draw different noise
    for r in (0, 1):  # exact resume under DDP: stopped at step 3 (mid-epoch), resumed, same weights
        res = torch.load(tmp_path / f"resumed{r}.pt", weights_only=True)
        assert res["steps"] == 4 and res["now"] == 1
        for k, v in r0["model"].items():
            assert torch.equal(v, res["model"][k]), (r, k)
