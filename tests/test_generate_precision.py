"""``precision="bf16"``: the denoiser's forwards on a bfloat16 copy, the sampler in float32; ``"int8"``: on a
copy with dynamically quantized Linear layers."""

import numpy as np
import pytest
import torch

from cospeech.cli.generate import PRECISIONS as CLI_PRECISIONS
from cospeech.errors import UserError
from cospeech.generation import PRECISIONS, WindowGenerator, generate

from test_generate import FAST, STYLE, TWO_AND_HALF, make_personalized, make_prior, speech


def test_precision_choices_and_bad_value():
    assert PRECISIONS == ("fp32", "bf16", "int8") and CLI_PRECISIONS == ("auto", *PRECISIONS)  # auto: resolve_precision
    from cospeech.eval.protocol import EvalConfig  # keeps its own copy of the names: it must agree
    assert all(EvalConfig(precision=p).precision == p for p in PRECISIONS)
    with pytest.raises(UserError, match="unknown precision"):
        EvalConfig(precision="fp16")
    with pytest.raises(UserError, match="unknown precision 'fp16'"):
        WindowGenerator(make_prior(), precision="fp16", **FAST)


def test_bf16_leaves_the_model_in_float32_and_unchanged():
    model = make_personalized()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    generate(model, speech(TWO_AND_HALF), style=STYLE, precision="bf16", **FAST)
    after = model.state_dict()
    assert all(v.dtype == torch.float32 for v in after.values())
    assert all(torch.equal(before[k], after[k]) for k in before)


def test_bf16_follows_fp32_closely_and_is_deterministic():
    model, audio = make_personalized(), speech(TWO_AND_HALF)
    ref = generate(model, audio, style=STYLE, seed=3, **FAST)
    a = generate(model, audio, style=STYLE, seed=3, precision="bf16", **FAST)
    b = generate(model, audio, style=STYLE, seed=3, precision="bf16", **FAST)
    assert a.dtype == np.float32 and a.shape == ref.shape
    np.testing.assert_array_equal(a, b)
    # unit vectors: a bfloat16 forward (8-bit mantissa) moves them by ~1e-2, not by a different motion
    assert 0 < np.abs(a - ref).max() < 0.1
    assert np.abs(a - ref).mean() < 0.01
    other_seed = generate(model, audio, style=STYLE, seed=4, **FAST)
    assert np.abs(other_seed - ref).mean() > 5 * np.abs(a - ref).mean()


def test_int8_quantizes_a_copy_follows_fp32_and_is_deterministic():
    """int8: the Linear layers of a copy are quantized (the model stays float32 and unchanged), the motion
    stays the fp32 one up to the quantization (much closer than another seed), the same inputs give the
    same output, and the copy is reused."""
    model, audio = make_personalized(), speech(TWO_AND_HALF)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    ref = generate(model, audio, style=STYLE, seed=3, **FAST)
    a, info = generate(model, audio, style=STYLE, seed=3, precision="int8", return_info=True, **FAST)
    b = generate(model, audio, style=STYLE, seed=3, precision="int8", **FAST)
    assert info["precision"] == "int8" and a.dtype == np.float32 and a.shape == ref.shape
    np.testing.assert_array_equal(a, b)
    assert 0 < np.abs(a - ref).mean()
    other_seed = generate(model, audio, style=STYLE, seed=4, **FAST)
    assert np.abs(other_seed - ref).mean() > 5 * np.abs(a - ref).mean()
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())
    g = WindowGenerator(model, style=STYLE, precision="int8", **FAST)
    assert g.net is not model.prior and g.net is WindowGenerator(model, style=STYLE, precision="int8", **FAST).net
    quantized = [m for m in g.net.modules() if type(m).__name__ == "Linear" and "quantized" in type(m).__module__]
    assert quantized and not any(type(m) is torch.nn.Linear for m in g.net.modules())


def test_int8_refuses_compile():
    with pytest.raises(UserError, match="int8 runs on the CPU and without --compile"):
        WindowGenerator(make_prior(), precision="int8", compile=True, **FAST)


def test_bf16_window_info_and_stream_record_the_precision():
    _, info = generate(make_prior(), speech(TWO_AND_HALF), precision="bf16", return_info=True, **FAST)
    assert info["precision"] == "bf16"
    _, info = generate(make_prior(), speech(TWO_AND_HALF), return_info=True, **FAST)
    assert info["precision"] == "fp32"


def test_bf16_zero_init_adapter_style_term_is_exactly_zero():
    """ε2 = ε1 for a zero-initialised adapter also in bfloat16: g_s changes nothing, bit for bit."""
    model, audio = make_personalized(zero_adapter=True), speech(TWO_AND_HALF)
    g6 = generate(model, audio, style=STYLE, g_s=6.0, seed=2, precision="bf16", **FAST)
    g_neg = generate(model, audio, style=STYLE * 3, g_s=-3.0, seed=2, precision="bf16", **FAST)
    np.testing.assert_array_equal(g6, g_neg)


def test_bf16_copy_is_reused_until_the_prior_weights_change():
    prior = make_prior()
    a = WindowGenerator(prior, precision="bf16", **FAST)
    b = WindowGenerator(prior, precision="bf16", **FAST)
    assert a.net is b.net and a.net is not prior
    assert WindowGenerator(prior, **FAST).net is prior  # fp32 eager: the model itself
    audio = speech(TWO_AND_HALF)
    before = generate(prior, audio, precision="bf16", **FAST)
    with torch.no_grad():
        prior.out_proj.bias.add_(0.5)  # an in-place update must not be served from the stale copy
    c = WindowGenerator(prior, precision="bf16", **FAST)
    assert c.net is not a.net
    assert not np.allclose(generate(prior, audio, precision="bf16", **FAST), before, atol=1e-3)


def test_compiled_forwards_equal_eager_ones():
    model, audio = make_personalized(), speech(TWO_AND_HALF)
    eager = generate(model, audio, style=STYLE, seed=1, **FAST)
    compiled, info = generate(model, audio, style=STYLE, seed=1, compile=True, return_info=True, **FAST)
    assert info["compiled"] is True
    np.testing.assert_allclose(compiled, eager, atol=1e-5, rtol=0)
