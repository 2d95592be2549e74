"""The typed, frozen sections of :class:`Config` (one per part of the system), their checks, and the presets.

Every default value of a model, a schedule or a training run lives here (the sampling defaults, in
:mod:`cospeech.config.sampling`).  A section's ``__post_init__`` rejects a bad value with a one-line
:class:`~cospeech.errors.UserError`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from ..errors import UserError


@dataclass(frozen=True, kw_only=True)
class AudioEncoderConfig:
    """Conv encoder over raw 16 kHz audio -> ``out_dim`` features per 15 Hz frame."""
    channels: int = 32
    out_dim: int = 32


@dataclass(frozen=True, kw_only=True)
class DenoiserConfig:
    """Transformer denoiser over the 34 frames of a window."""
    width: int = 128
    depth: int = 4
    heads: int = 4
    ff_mult: int = 4
    dropout: float = 0.1


@dataclass(frozen=True, kw_only=True)
class DiffusionConfig:
    """Linear beta schedule, what the denoiser predicts (ε in the paper), classifier-free guidance.

    The guidance scales here are the package's only defaults (paper Eq. 4):
    ε̂ = ε0 + g_a(ε1 − ε0) + w_s(t)(ε2 − ε1), w_s(t) = ``g_s`` at every
    denoising step when ``g_s_max_t`` is None, else ``g_s`` for timesteps
    t <= ``g_s_max_t`` (0-based index in ``[0, steps − 1]``, 0 = least noise)
    and 1 above it (the plain style-conditional branch: guidance in a limited
    interval, Kynkäänniemi et al. 2024).  ``guidance_lowpass`` σ > 0 (frames):
    the extrapolation terms are low-passed in time, ε̂ = ε2 + (g_a − 1) LP_σ(ε1 − ε0)
    + (w_s − 1) LP_σ(ε2 − ε1); 0 = none.  See :mod:`cospeech.diffusion.guidance`.
    """
    steps: int = 500
    beta_start: float = 1e-4
    beta_end: float = 0.02
    null_context_prob: float = 0.1  # whole context -> learned null, in training
    #: what the denoiser outputs: "eps" (the paper), "x0" (MDM), "v" or "edm"
    #: (preconditioned x0); see cospeech.diffusion.parameterization.
    prediction: str = "eps"
    #: σ_d of "edm": ≈ the std of model-space windows (0.35 on the tiny world's prior split)
    sigma_data: float = 0.35
    velocity_weight: float = 0.0  # λ of the x̂0 frame-difference loss term (0 = plain MSE)
    g_a: float = 1.15  # audio guidance
    g_s: float = 6.0  # style guidance
    g_s_max_t: int | None = None  # style guidance interval: g_s for t <= g_s_max_t, 1 above; None = every t
    guidance_lowpass: float = 0.0  # σ (frames) of the low-pass guidance; 0 = the plain combination

    def __post_init__(self) -> None:
        if self.prediction not in ("eps", "x0", "v", "edm"):
            raise UserError(f"diffusion.prediction must be eps, x0, v or edm, got {self.prediction!r}")
        if not self.sigma_data > 0:
            raise UserError(f"diffusion.sigma_data must be > 0, got {self.sigma_data}")
        if not self.velocity_weight >= 0:
            raise UserError(f"diffusion.velocity_weight must be >= 0, got {self.velocity_weight}")
        check_g_s_max_t(self.g_s_max_t, self.steps, "diffusion.g_s_max_t")
        check_lowpass(self.guidance_lowpass, "diffusion.guidance_lowpass")


#: the largest temporal smoothing σ :class:`WindowGenerator` takes, frames (3σ must fit in a 34-frame window)
MAX_SMOOTH = 5.0


def check_smooth(value: Any, what: str = "smooth") -> float:
    """``value`` as a smoothing σ in frames: a finite number in ``[0, MAX_SMOOTH]``, else a one-line UserError."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise UserError(f"{what} must be a number of frames (a Gaussian's σ), got {value!r}") from None
    if isinstance(value, bool) or not (math.isfinite(v) and 0.0 <= v <= MAX_SMOOTH):
        raise UserError(f"{what} must be a σ in frames between 0 and {MAX_SMOOTH:g}, got {value!r}")
    return v


def check_lowpass(value: Any, what: str = "guidance_lowpass") -> float:
    """``value`` as the low-pass guidance σ in frames: the same range as a smoothing σ (:func:`check_smooth`)."""
    return check_smooth(value, what)


def check_g_s_max_t(value: Any, steps: int, what: str = "g_s_max_t") -> int | None:
    """``value`` as the style-guidance interval's last timestep: None, or an int in ``[0, steps − 1]``;
    anything else is a one-line :class:`UserError` naming ``what``."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < int(steps):
        raise UserError(f"{what} must be a timestep index between 0 and {int(steps) - 1} (or none), got {value!r}")
    return int(value)


@dataclass(frozen=True, kw_only=True)
class StyleEncoderConfig:
    """Style encoder E_phi: (34, 126) window -> ``embed_dim`` style vector."""
    kind: str = "attention"  # attention | gru | tcn
    hidden: int = 128
    mid: int = 64
    heads: int = 4
    embed_dim: int = 256
    variational: bool = False
    dropout: float = 0.1


@dataclass(frozen=True, kw_only=True)
class AdapterConfig:
    """2-layer MLP s (256) -> 128, additive input bias + per-block AdaLN heads."""
    hidden: int = 128
    null_style_prob: float = 0.1


@dataclass(frozen=True, kw_only=True)
class TrainConfig:
    """One training loop shared by every recipe."""
    epochs: int = 10
    batch_size: int = 128
    lr: float = 5e-4
    betas: tuple[float, float] = (0.5, 0.999)
    grad_clip: float = 10.0
    ema: float = 0.0  # 0 disables EMA
    seed: int = 0
    num_workers: int = 0
    #: the learning rate falls linearly to 0 over the run's last ``cooldown_steps`` optimizer steps
    #: (warmup-stable-decay); 0 keeps it constant.  A constant-rate run may be resumed with a cooldown
    #: that starts at or after its checkpoint (the branch is exact: the steps before are the same).
    cooldown_steps: int = 0

    def __post_init__(self) -> None:
        if isinstance(self.cooldown_steps, bool) or not isinstance(self.cooldown_steps, int) or self.cooldown_steps < 0:
            raise UserError(f"train.cooldown_steps must be an integer >= 0, got {self.cooldown_steps!r}")


@dataclass(frozen=True, kw_only=True)
class WarmupConfig:
    """CE speaker-classification warm-up of E_phi (``cospeech train encoder``).

    ``epochs`` replaces ``train.epochs`` (the prior's) for this recipe;
    ``val_fraction`` of each speaker's windows (the tail of its last clip)
    is held out for validation accuracy; ``kl_weight`` scales the VAE
    head's KL term (ignored for a deterministic head).
    """
    epochs: int = 30
    val_fraction: float = 0.1
    kl_weight: float = 1e-3


@dataclass(frozen=True, kw_only=True)
class RefineConfig:
    """Joint refinement of E_phi + adapter under the diffusion loss (``cospeech train refine``).

    ``epochs`` replaces ``train.epochs`` (paper: 20); the style embedding of
    a target window is the mean of E_phi over ``ref_windows`` consecutive
    windows (stride 10; 12 = one 144-frame enrollment segment) of *another*
    recording of the same speaker; ``kl_weight`` for a variational encoder.
    """
    epochs: int = 20
    ref_windows: int = 12
    kl_weight: float = 1e-3
    share_refs: bool = True  # one reference segment per target clip in a batch (see refine_loss)
    style_noise: float = 0.0  # Gaussian noise on s, relative to its RMS (see refine_loss)
    arm_weight: float = 1.0  # loss weight of the 4 arm bones' 12 floats vs the rest (mean weight kept 1)
    #: λ of the x̂0 frame-difference term in the refinement's loss (see refine_loss); None = the prior's own
    #: ``diffusion.velocity_weight``, which the refinement otherwise inherits with the rest of the objective
    velocity_weight: float | None = None
    #: identities of the held-in splits left out of refinement, so that the operating point g_s can be
    #: chosen on people the adapter never saw (``cospeech tune-guidance``); 0 = refine on all of them
    val_speakers: int = 0

    def __post_init__(self) -> None:
        v = self.velocity_weight
        if v is not None and not (math.isfinite(v) and v >= 0):
            raise UserError(f"refine.velocity_weight must be a finite number >= 0 or none, got {v}")


@dataclass(frozen=True, kw_only=True)
class LoRAConfig:
    """Per-user LoRA baseline (``cospeech train lora``).

    ``epochs`` and ``lr`` replace ``train.epochs``/``train.lr`` (paper: 60
    epochs); ``rank`` r and ``alpha`` (0 = r, i.e. scaling alpha/r = 1) of
    the factors; ``dropout`` on the LoRA input; ``frames``: how much of the
    person's motion is used, from the start of their first clip
    (144 = the 12 enrollment windows).
    """
    epochs: int = 60
    lr: float = 1e-3
    rank: int = 8
    alpha: float = 0.0
    dropout: float = 0.0
    frames: int = 144


@dataclass(frozen=True, kw_only=True)
class DistillConfig:
    """Guidance + progressive step distillation of a personalized run (``cospeech train distill``).

    Stage 1 (guidance, Meng et al. 2023): ``guidance_steps`` optimizer steps
    teach a student, initialised from the teacher, the teacher's composite
    ε̂ = ε0 + g_a(ε1 − ε0) + g_s(ε2 − ε1) in ONE forward, for g_a ~ U``g_a_range``
    and g_s ~ U``g_s_range`` (``default_share`` of the examples at the run's own
    g_a, g_s instead), the null style s∅ on ``null_style_prob`` of them, t ~ U{0..T−1}.
    Stage 2 (progressive, Salimans & Ho 2022): from ``start_steps`` (N0) deterministic
    DDIM steps on the nested trailing grid, rounds of ``round_steps`` optimizer steps
    halve the steps until ``steps``; ``start_steps / steps`` must be a power of two.
    ``lr``: Adam learning rate of every stage (replaces ``train.lr``).

    ``student``: the student design (:mod:`cospeech.models.student`): ``"heads"`` (main + (g_a − 1)Δa
    + (g_s − 1)Δs on one trunk), ``"block"`` (the same with a transformer block of Δa's own) or the
    first run's ``"embedding"``.  Stage 1 of a "heads" student
    supervises its three outputs separately: main vs the teacher's ε2 (weight 1), Δa vs ε1 − ε0 and
    Δs vs ε2 − ε1 weighted ``delta_weight`` · (g − 1)² at the run's own (g_a, g_s) (how their errors
    enter the composite there), each example's Δ error relative to its own target's size
    (``delta_norm`` "example"; "none": plain MSEs), plus ``composite_weight`` × the composite's error
    at the drawn scales.
    """
    steps: int = 4
    #: 16 -> 8 -> 4: two rounds (what the first tiny run used, issue #20; N0 = 32 was not tried)
    start_steps: int = 16
    #: the shipped student's lengths (``docs/shipped/distill/shipped_teacher``): stage 1 at 500 steps
    #: (batch 128) and two rounds of 350, about 18 min on 2 cores; the first tiny run used 1,600 for stage 1
    guidance_steps: int = 500
    round_steps: int = 350
    lr: float = 1e-4
    g_a_range: tuple[float, float] = (1.0, 5.0)
    g_s_range: tuple[float, float] = (0.0, 8.0)
    default_share: float = 0.2
    null_style_prob: float = 0.1
    student: str = "heads"
    delta_weight: float = 1.0
    delta_norm: str = "example"
    #: lr multiplier of a "heads" student's Δ heads (``lr`` x it; they start at zero, the trunk at the teacher):
    #: 5 as in the second run (at 1x the audio-guidance head had learned 14 % of its target in 200 steps)
    head_lr_scale: float = 5.0
    composite_weight: float = 0.0
    #: share of stage 1's examples whose x_t is moved onto the teacher's guided trajectory (one DDIM step of
    #: its composite from t + ``trajectory_jump``; :func:`~cospeech.training.recipes.distill.guided_jump`)
    trajectory_share: float = 0.0
    trajectory_jump: int = 32
    #: the distributional stage (:mod:`cospeech.training.recipes.distill_match`) after the last round:
    #: optimizer steps (0 = none), teacher DDPM-500 samples in its pool, pool entries per batch, student
    #: samples per entry (m >= 2), the share of entries at the run's own scales, and the velocity part's
    #: weight in the energy score's features.  The defaults are the shipped student's recipe, chosen on the
    #: validation people (session 13's try 14 on the shipped teacher): without this stage every student
    #: of the shipped teacher kept only 0.61-0.65x the teacher's DDPM-500 speed; with its 500 steps it
    #: meets the two-sided bar at fresh seeds (``docs/shipped/distill/shipped_teacher``)
    match_steps: int = 500
    match_pool: int = 1024
    #: consecutive windows per streamed chain of the pool (window 0 from the mean pose, as generation starts)
    match_chain: int = 4
    match_batch: int = 16
    match_samples: int = 4
    match_default_share: float = 0.5
    match_velocity: float = 1.0
    #: the energy score's feature space: "bones" (one score per bone trajectory) or "window" (one per window)
    match_space: str = "bones"
    #: train on the student's own streams: a batch is match_batch / match_chain whole chains of the pool,
    #: window j + 1 of each student sample seeded with that sample's own window j (not the teacher's)
    match_rollout: bool = True
    #: the weight ρ of the energy score's spread term (1 = the proper score; below 1 narrower samples win)
    match_repel: float = 0.88
    #: weight μ of a second energy score on each window's per-frame arm speed (the quantity the
    #: speech-motion coupling correlates with the speech energy); 0 = off
    match_speed: float = 0.5
    #: weight ν of a third energy score on each stream's style: the mean over its windows of the frozen
    #: E_φ's μ (the person's identity as the method's own encoder sees it); 0 = off
    match_style: float = 0.0
    #: weight of a fourth energy score on each stream's posture: its mean arm pose over all its frames; 0 = off
    match_posture: float = 0.0

    def __post_init__(self) -> None:
        if self.match_steps < 0:
            raise UserError(f"distill.match_steps must be >= 0, got {self.match_steps}")
        if self.match_pool < 1:
            raise UserError(f"distill.match_pool must be >= 1, got {self.match_pool}")
        if self.match_chain < 1:
            raise UserError(f"distill.match_chain must be >= 1, got {self.match_chain}")
        if self.match_batch < 1:
            raise UserError(f"distill.match_batch must be >= 1, got {self.match_batch}")
        if self.match_samples < 2:
            raise UserError(f"distill.match_samples must be >= 2 (the energy score's spread term), "
                            f"got {self.match_samples}")
        if not 0.0 <= self.match_default_share <= 1.0:
            raise UserError(f"distill.match_default_share must be in [0, 1], got {self.match_default_share}")
        if self.match_rollout and (self.match_batch % self.match_chain or self.match_pool < self.match_chain):
            raise UserError(f"distill.match_rollout trains whole chains: distill.match_batch ({self.match_batch}) must be "
                            f"a multiple of distill.match_chain ({self.match_chain}) and distill.match_pool "
                            f"({self.match_pool}) at least one chain")
        if self.match_space not in ("bones", "window"):
            raise UserError(f"distill.match_space must be bones or window, got {self.match_space!r}")
        if not (math.isfinite(self.match_repel) and 0 < self.match_repel <= 1):
            raise UserError(f"distill.match_repel must be in (0, 1], got {self.match_repel}")
        for name in ("match_posture", "match_style", "match_speed", "match_velocity"):  # weights of the score's terms
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise UserError(f"distill.{name} must be a finite number >= 0, got {v}")
        for name in ("steps", "start_steps"):
            if getattr(self, name) < 1:
                raise UserError(f"distill.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("guidance_steps", "round_steps"):
            if getattr(self, name) < 0:
                raise UserError(f"distill.{name} must be >= 0, got {getattr(self, name)}")
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise UserError(f"distill.lr must be a finite number > 0, got {self.lr}")
        for name in ("g_a_range", "g_s_range"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise UserError(f"distill.{name} must be two finite numbers lo <= hi, got {(lo, hi)}")
        if self.trajectory_jump < 0:
            raise UserError(f"distill.trajectory_jump must be >= 0, got {self.trajectory_jump}")
        for name in ("default_share", "null_style_prob", "trajectory_share"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise UserError(f"distill.{name} must be in [0, 1], got {getattr(self, name)}")
        if self.delta_norm not in ("example", "none"):
            raise UserError(f"distill.delta_norm must be example or none, got {self.delta_norm!r}")
        if self.student not in ("heads", "block", "embedding"):
            raise UserError(f"distill.student must be heads, block or embedding, got {self.student!r}")
        if not (math.isfinite(self.head_lr_scale) and self.head_lr_scale > 0):
            raise UserError(f"distill.head_lr_scale must be a finite number > 0, got {self.head_lr_scale}")
        for name in ("delta_weight", "composite_weight"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise UserError(f"distill.{name} must be a finite number >= 0, got {getattr(self, name)}")

    def rounds(self, steps: int | None = None, what: str = "distill.steps") -> list[int]:
        """The step counts of the progressive rounds, e.g. ``[16, 8, 4]`` for 32 -> 4 (empty for N0 = steps).

        A one-line :class:`UserError` (naming ``what``) unless ``start_steps = steps · 2^r``.  With a
        distributional stage (``match_steps`` > 0) any ``steps`` <= ``start_steps`` is allowed: the
        rounds halve down to the fewest steps >= ``steps`` and the match stage trains its own
        ``steps``-step chain from there (e.g. 16 -> 8 -> 4, then match to 3)."""
        n = self.steps if steps is None else int(steps)
        r, m = 0, self.start_steps
        if n < 1:
            raise UserError(f"{what} must be >= 1, got {n}")
        if self.match_steps > 0 and n > self.start_steps:
            raise UserError(f"{what} {n} is more than distill.start_steps {self.start_steps}")
        while m > n and m % 2 == 0 and (self.match_steps == 0 or m // 2 >= n):
            m //= 2
            r += 1
        if m != n and self.match_steps == 0:
            halvings = [self.start_steps >> k for k in range(self.start_steps.bit_length())
                        if (self.start_steps >> k) << k == self.start_steps]
            raise UserError(f"{what} {n} is not distill.start_steps {self.start_steps} halved a whole number of "
                            f"times (choose from {', '.join(map(str, halvings))})")
        return [self.start_steps >> k for k in range(1, r + 1)]


@dataclass(frozen=True, kw_only=True)
class Config:
    preset: str = "tiny"
    audio: AudioEncoderConfig = field(default_factory=AudioEncoderConfig)
    denoiser: DenoiserConfig = field(default_factory=DenoiserConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    style: StyleEncoderConfig = field(default_factory=StyleEncoderConfig)
    adapter: AdapterConfig = field(default_factory=AdapterConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    warmup: WarmupConfig = field(default_factory=WarmupConfig)
    refine: RefineConfig = field(default_factory=RefineConfig)
    lora: LoRAConfig = field(default_factory=LoRAConfig)
    distill: DistillConfig = field(default_factory=DistillConfig)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


PRESETS: dict[str, Config] = {
    # x0-prediction: a CPU-sized prior trained for minutes cannot place ε precisely enough at high noise
    # (see cospeech.diffusion.parameterization and the prior recipe); the paper preset keeps ε.
    # arm_weight 4: the 30 finger bones are 71 % of the vector and drown the 4 arm bones that NAO plays;
    # unweighted, the adapter leaves unseen people's arms near-static in joint space (robot SRA at chance)
    "tiny": Config(preset="tiny", diffusion=DiffusionConfig(prediction="x0"), refine=RefineConfig(arm_weight=4.0)),
    "paper": Config(
        preset="paper",
        audio=AudioEncoderConfig(channels=64, out_dim=32),
        denoiser=DenoiserConfig(width=512, depth=8, heads=8),
        style=StyleEncoderConfig(hidden=512, mid=128, heads=4, embed_dim=256),
        adapter=AdapterConfig(hidden=128),
        train=TrainConfig(epochs=500, batch_size=128),
    ),
}


def preset(name: str) -> Config:
    try:
        return PRESETS[name]
    except KeyError:
        raise UserError(f"unknown preset {name!r} (choose from {', '.join(PRESETS)})") from None
