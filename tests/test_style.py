"""Style files (format, corruption, model fingerprints) and style arithmetic (cospeech.style)."""

import json

import numpy as np
import pytest
import torch

from cospeech import checkpoint
from cospeech.config import build_config
from cospeech.errors import UserError
from cospeech.models import build_personalized
from cospeech.enrollment import enroll_style
from cospeech.style import (FORMAT, Style, StyleError, check_compatible, interpolate, load_style,
                            mix, model_fingerprint, save_style)
from conftest import smooth_dirvec

SMALL = ["denoiser.width=32", "denoiser.depth=1", "denoiser.heads=2", "style.hidden=32",
         "style.mid=16", "style.heads=2", "audio.channels=8"]


def make_run(run_dir, seed=0, *, perturb=True):
    """A tiny random-weight personalized checkpoint at ``run_dir/model.safetensors``; returns (model, cfg).

    ``perturb`` moves the adapter off its zero init so that the style changes the output.
    """
    cfg = build_config(overrides=SMALL)
    torch.manual_seed(seed)
    m = build_personalized(cfg)
    if perturb:
        with torch.no_grad():
            g = torch.Generator().manual_seed(seed + 1)
            for p in m.denoiser.adapter.parameters():
                p.add_(0.2 * torch.randn(p.shape, generator=g))
    run_dir.mkdir(parents=True, exist_ok=True)
    checkpoint.save(run_dir / "model.safetensors", m, kind="personalized", cfg=cfg)
    return m, cfg


def cli(argv):
    """Run the cospeech CLI with this work's commands registered."""
    import cospeech.cli as c
    old, c.COMMANDS = c.COMMANDS, ("enroll", "generate", "style")
    try:
        return c.main(argv)
    finally:
        c.COMMANDS = old


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    make_run(root / "a", seed=0)
    make_run(root / "b", seed=5)
    return root


def fake_style(fp="sha256:" + "0" * 64, seed=0, **prov):
    return Style(np.random.default_rng(seed).normal(size=256).astype(np.float32), fp, prov)


def test_round_trip_keeps_everything(tmp_path):
    s = fake_style(kind="enrollment", speaker="alice", frames=[0, 144])
    path = save_style(tmp_path / "alice.style.npz", s)
    back = load_style(path)
    assert np.array_equal(back.embedding, s.embedding) and back.embedding.dtype == np.float32
    assert back.model_fingerprint == s.model_fingerprint
    assert back.provenance == s.provenance and back.speaker == "alice" and back.path == path
    with np.load(path, allow_pickle=False) as z:  # plain numpy, no pickles
        assert str(z["format"]) == FORMAT and int(z["version"]) == 1
        assert json.loads(str(z["provenance"]))["speaker"] == "alice"
    assert not list(tmp_path.glob(".*"))  # no temp files left


def test_enrolled_style_records_its_model_and_source(tmp_path, runs):
    from cospeech.io import save_motion
    save_motion(tmp_path / "m.npz", smooth_dirvec(200), speaker=np.array("carol"))
    s = enroll_style(runs / "a", tmp_path / "m.npz", start_s=2.0)
    info = checkpoint.read_info(runs / "a")
    assert s.model_fingerprint == info.fingerprint and s.embedding.shape == (256,)
    p = s.provenance
    assert p["kind"] == "enrollment" and p["frames"] == [30, 174] and p["seconds"] == [2.0, 11.6]
    assert p["source"] == {"path": str(tmp_path / "m.npz"), "kind": "motion", "fps_in": 15.0}
    assert p["speaker"] == "carol" and p["encoder"] == {"kind": "attention", "variational": False, "embed_dim": 256}
    assert p["cospeech_version"] and p["created"] and p["model"].endswith("model.safetensors")
    # an in-memory model gives the same embedding and, hashed, the same fingerprint
    model, _ = checkpoint.load(runs / "a")
    s2 = enroll_style(model, tmp_path / "m.npz", start_s=2.0)
    assert np.array_equal(s2.embedding, s.embedding) and s2.model_fingerprint == s.model_fingerprint
    assert model_fingerprint(model) == info.fingerprint
    # a bare (T, 126) array at 15 Hz works too
    s3 = enroll_style(model, smooth_dirvec(200), start_s=2.0)
    assert np.array_equal(s3.embedding, s.embedding) and s3.provenance["source"]["kind"] == "array"


@pytest.mark.parametrize("damage", ["garbage", "truncated", "motion", "no_embedding", "bad_json", "nan",
                                    "version", "empty"])
def test_corrupt_style_files_are_clear_errors(tmp_path, damage):
    good = save_style(tmp_path / "good.style.npz", fake_style())
    path = tmp_path / "bad.style.npz"
    with np.load(good) as z:
        arrays = {k: z[k] for k in z.files}
    if damage == "garbage":
        path.write_bytes(b"not a zip file at all")
    elif damage == "truncated":
        path.write_bytes(good.read_bytes()[:300])
    elif damage == "empty":
        path.write_bytes(b"")
    elif damage == "motion":
        np.savez(path, dirvec=smooth_dirvec(10), fps=np.float32(15))
    else:
        if damage == "no_embedding":
            del arrays["embedding"]
        elif damage == "bad_json":
            arrays["provenance"] = np.array("{not json")
        elif damage == "nan":
            arrays["embedding"][3] = np.nan
        elif damage == "version":
            arrays["version"] = np.array(99)
        with open(path, "wb") as f:
            np.savez(f, **arrays)
    with pytest.raises(StyleError) as e:
        load_style(path)
    msg = str(e.value)
    assert "bad.style.npz" in msg and "\n" not in msg
    if damage == "motion":
        assert "motion file" in msg
    if damage == "version":
        assert "version 99" in msg
    with pytest.raises(StyleError, match="no such style file"):
        load_style(tmp_path / "missing.style.npz")
    assert isinstance(e.value, UserError)  # exit 2 in the CLI


def test_style_of_another_model_is_refused_naming_both_fingerprints(tmp_path, runs):
    from cospeech.io import save_motion
    save_motion(tmp_path / "m.npz", smooth_dirvec(150))
    s = save_style(tmp_path / "s.style.npz", enroll_style(runs / "a", tmp_path / "m.npz"))
    s = load_style(s)
    fa, fb = checkpoint.read_info(runs / "a").fingerprint, checkpoint.read_info(runs / "b").fingerprint
    assert fa != fb
    check_compatible(s, checkpoint.read_info(runs / "a"))  # its own model: fine
    with pytest.raises(StyleError) as e:
        check_compatible(s, checkpoint.read_info(runs / "b"))
    msg = str(e.value)
    assert fa in msg and fb in msg and "s.style.npz" in msg and "cospeech enroll" in msg
    model_b, _ = checkpoint.load(runs / "b")
    with pytest.raises(StyleError, match=fb):
        check_compatible(s, model_b)


def test_interpolation_endpoints_and_midpoint():
    a, b = fake_style(seed=1, speaker="a"), fake_style(seed=2, speaker="b")
    assert np.array_equal(interpolate(a, b, 0.0).embedding, a.embedding)
    assert np.array_equal(interpolate(a, b, 1.0).embedding, b.embedding)
    mid = interpolate(a, b, 0.3)
    np.testing.assert_allclose(mid.embedding, 0.7 * a.embedding + 0.3 * b.embedding, rtol=1e-6, atol=1e-6)
    assert mid.model_fingerprint == a.model_fingerprint
    p = mid.provenance
    assert p["kind"] == "interpolation" and p["w"] == 0.3 and p["a"]["provenance"]["speaker"] == "a"
    assert p["speaker"] is None
    with pytest.raises(StyleError, match="finite"):
        interpolate(a, b, float("nan"))


def test_mix_is_the_weighted_mean_and_refuses_mixed_models():
    a, b, c = (fake_style(seed=k) for k in (1, 2, 3))
    np.testing.assert_allclose(mix([a, b]).embedding, (a.embedding + b.embedding) / 2, atol=1e-6)
    np.testing.assert_allclose(mix([a, b, c], [1, 1, -1]).embedding, a.embedding + b.embedding - c.embedding,
                               atol=1e-5)
    assert np.array_equal(mix([a]).embedding, a.embedding)
    np.testing.assert_allclose(mix([a, b], [0.7, 0.3]).embedding, interpolate(a, b, 0.3).embedding, atol=1e-6)
    other = fake_style("sha256:" + "f" * 64, seed=4)
    with pytest.raises(StyleError, match="different models"):
        mix([a, other])
    with pytest.raises(StyleError, match="different models"):
        interpolate(a, other, 0.5)
    with pytest.raises(StyleError, match="non-zero sum"):
        mix([a, b], [1, -1])
    with pytest.raises(StyleError, match="2 weights for 3"):
        mix([a, b, c], [1, 2])


def test_style_cli_mix_and_info(tmp_path, runs, capsys):
    fp = checkpoint.read_info(runs / "a").fingerprint
    a = save_style(tmp_path / "a.style.npz", fake_style(fp, seed=1, kind="enrollment", speaker="ann",
                                                        frames=[0, 144], seconds=[0, 9.6],
                                                        source={"path": "x.npz", "kind": "motion"}))
    b = save_style(tmp_path / "b.style.npz", fake_style(fp, seed=2))
    c = save_style(tmp_path / "c.style.npz", fake_style(fp, seed=3))
    assert cli(["style", "mix", str(a), str(b), "--weight", "0.3", "--out", str(tmp_path / "ab.style.npz")]) == 0
    ab = load_style(tmp_path / "ab.style.npz")
    assert np.array_equal(ab.embedding, interpolate(load_style(a), load_style(b), 0.3).embedding)
    assert cli(["style", "mix", str(a), str(b), str(c), "--weights", "1,1,-1",
                "--out", str(tmp_path / "abc.style.npz")]) == 0
    assert load_style(tmp_path / "abc.style.npz").provenance["weights"] == [1.0, 1.0, -1.0]
    capsys.readouterr()
    assert cli(["style", "info", str(a), str(tmp_path / "ab.style.npz"), "--model", str(runs / "a")]) == 0
    out = capsys.readouterr().out
    assert "ann" in out and "interpolation" in out and "matches --model" in out and fp in out
    assert "jitter       not recorded" in out  # these styles carry no enrolled jitter
    assert cli(["style", "info", str(a), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["speaker"] == "ann" and abs(d["norm"] - load_style(a).norm) < 1e-5 and d["jitter"] is None
    j = save_style(tmp_path / "j.style.npz", Style(load_style(a).embedding, fp, {}, jitter=0.0125))
    assert cli(["style", "info", str(j)]) == 0 and "jitter       1.25 % of the enrolled motion" in capsys.readouterr().out
    # errors: one line, exit 2, nothing written
    assert cli(["style", "info", str(a), "--model", str(runs / "b")]) == 2
    assert cli(["style", "mix", str(a), str(b), str(c), "--weight", "0.5", "--out", str(tmp_path / "x.style.npz")]) == 2
    assert cli(["style", "mix", str(a), str(b), "--weights", "1", "--out", str(tmp_path / "x.style.npz")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("cospeech style: error:") for line in err)
    assert not (tmp_path / "x.style.npz").exists()


@pytest.mark.parametrize("path", [["enroll"], ["generate"], ["style"], ["style", "info"], ["style", "mix"]])
def test_help(path, capsys):
    with pytest.raises(SystemExit) as e:
        cli([*path, "--help"])
    assert e.value.code == 0 and "usage:" in capsys.readouterr().out
