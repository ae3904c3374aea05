"""Typed, frozen run configs (the CLI is generated from them by tyro), thesis presets, and loading config.json.

Fields that the thesis sets per difficulty (Appendix A, Table 1) default to ``None`` = "from the
preset"; ``resolve`` returns a new, fully specified config — the one saved as config.json, so a
saved run re-runs exactly. Configs are never mutated after parsing.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, cast

from teamgail.algos.ppo import EASY_SEGMENTS, PPOConfig
from teamgail.algos.rollout import rollout_length
from teamgail.algos.step import PRECISIONS, Precision
from teamgail.envs.registry import check_env_id, is_user_env
from teamgail.errors import TeamGailError
from teamgail.experiment.config_json import from_dict as from_dict
from teamgail.experiment.config_json import to_dict as to_dict
from teamgail.experiment.device import DEVICES, Device
from teamgail.experiment.methods import method_spec, methods_with_channel
from teamgail.nn.channel import ChannelConfig, check_channel_use
from teamgail.seeds import check_seed

Method = Literal["rl", "ours", "nocomm-lfd", "comm-lfd", "control"]
CommMode = Literal["none", "concat", "attention"]
Preset = Literal["auto", "easy", "medium", "hard"]
DiscriminatorKind = Literal["local", "central", "mixed"]
RewardKind = Literal["log_d", "neg_log_one_minus_d", "logit"]
BCMode = Literal["none", "pretrain", "online"]


@dataclass(frozen=True)
class PresetValues:
    """The per-difficulty hyperparameters of thesis Appendix A."""

    hidden: int
    comm: CommMode
    segments_per_minibatch: int
    iterations: int
    reconstruction: float
    bc_weight: float
    bc: BCMode


# λ2 = 10^-0.5: the middle of the thesis' tuned range [10^-1.5, 10^0] on its 2-steps-per-decade grid.
PRESETS: dict[str, PresetValues] = {
    "easy": PresetValues(64, "concat", EASY_SEGMENTS, 500, reconstruction=0.1, bc_weight=0.0, bc="none"),
    "medium": PresetValues(256, "attention", 32, 200, reconstruction=0.01, bc_weight=10**-0.5, bc="online"),
    "hard": PresetValues(256, "attention", 32, 200, reconstruction=0.01, bc_weight=10**-0.5, bc="online"),
}


@dataclass(frozen=True)
class ModelConfig:
    """Team policy and critic sizes (thesis §4.1)."""

    hidden: int | None = None
    """GRU and layer width H (preset: 64 easy, 256 medium/hard)."""
    comm: CommMode | None = None
    """Differentiable channel: none, concat (easy preset) or attention (medium/hard preset)."""
    message_dim: int | None = None
    """Message size M; None sends the GRU state itself (M = H)."""
    share_within_class: bool = True
    """One parameter set per agent class (False: one per agent)."""
    critic_hidden: int | None = None
    """Critic MLP width (None: the policy's H)."""


@dataclass(frozen=True)
class ImitationConfig:
    """The imitation methods' discriminator, reward and auxiliary losses (thesis §4.2–§4.5, Appendix A)."""

    discriminator: DiscriminatorKind | None = None
    """local D_i(o_i, a_i), central D(o, a) or mixed D_i(o, a_i) (default: mixed; local for nocomm-lfd)."""
    disc_lr: float | None = None
    """Discriminator Adam lr (default: thesis 1e-5, central 1e-3). The reference code's mixed and local
    discriminators silently ran at 1e-3; pass 1e-3 to reproduce that."""
    disc_hidden: int = 64
    """Width of the discriminator's 2-layer MLP."""
    disc_batch: int = 128
    """Policy and expert transitions per discriminator step."""
    disc_replay: int = 1
    """Rollouts the discriminator's policy side draws from: the fresh one and the ones before it, pooled
    (off-policy, as DAC's replay buffer). 1, the thesis': the fresh rollout only."""
    disc_history: int = 1
    """Steps each discriminator observation spans: k > 1 joins every agent's observation to its k − 1 before and
    the actions taken there, zero before the episode's start (discriminators/history.py; not in the thesis,
    whose discriminator judges one step). 1: the step alone."""
    disc_schedule: Literal["rollout", "minibatch"] = "rollout"
    """Discriminator steps per iteration: rollout = rollout_steps // disc_batch, each rollout transition once (the
    reference code's schedule, 32 easy); minibatch = one per PPO minibatch, epochs × minibatches per epoch (192
    easy), the reading of thesis §4.4, where a minibatch updates "the discriminator and the policy simultaneously"."""
    grad_penalty: float = 0.0
    """λ_GP, weight of a gradient penalty on L_D: WGAN-GP's (‖∇ℓ‖ − 1)² at interpolated expert and policy inputs,
    as DAC puts it on GAIL (10 there). Not in the thesis; 0 keeps it out."""
    reward: RewardKind = "log_d"
    """Reward from the logit ℓ: log_d = log D (≤ 0, per-step cost), neg_log_one_minus_d = -log(1-D), logit = ℓ."""
    absorbing: bool = False
    """Absorbing states (Kostrikov et al. 2019; not in the thesis): a terminated step also earns γ r_a / (1 - γ),
    r_a being the reward of a learned absorbing-state logit, so ending an episode early no longer pays by itself."""
    reconstruction: float | None = None
    """λ1, weight of the reconstruction loss L_R (preset: 0.1 easy, 0.01 medium/hard; 0 for nocomm-lfd)."""
    reconstruction_reduction: Literal["mean", "sum"] = "mean"
    """L_R over the M message dimensions: mean (the reference code's; λ1 then acts M times weaker) or sum (the
    squared norm of thesis Eq. 3)."""
    reverse_hidden: int = 64
    """Width of the reverse (reconstruction) model; the thesis does not give it. 64 like the discriminator:
    at H = 256 the attention reverse model cost as much as the policy update (measured, medium preset)."""
    bc: BCMode | None = None
    """Behavioural cloning: none, pretrain (offline epochs before iteration 1) or online (λ2·L_BC with every
    PPO minibatch) (preset: none easy, online medium/hard; none for control)."""
    bc_weight: float | None = None
    """λ2, weight of the online BC loss (preset: 0 easy, 10^-0.5 medium/hard); used only with bc online."""
    bc_segments: int | None = None
    """Demo segments per BC batch (default: ppo.segments_per_minibatch); segment length is ppo.segment_length."""
    pretrain_epochs: int = 10
    """Passes over the demonstrations with bc pretrain."""
    pretrain_lr: float | None = None
    """Adam lr of the bc pretrain epochs (default: ppo.lr, the thesis' one rate). At ppo.lr 1e-3 the first
    online iteration undoes a pretrained pcp-10x10 team; ppo.lr 1e-4 after pretraining at 1e-3 keeps it
    (studies/pretrain_probe.py, docs/results.md Fig. 6)."""
    demo_steps: int = 10_000
    """Transitions of expert demonstrations generated when no --demos file is given (10,000: the reference code's
    number; the thesis does not give the dataset's size)."""
    demo_seed: int | None = None
    """Seed of the generated demonstrations (default: the run's seed)."""


@dataclass(frozen=True)
class TrainConfig:
    """One training run: environment, method, model, PPO and bookkeeping."""

    env: str = "pcp-5x5"
    """Environment id (see `teamgail envs`)."""
    method: Method = "rl"
    """rl = environment reward (+ BC only when imitation.bc is set); ours = differentiable channel + mixed
    discriminator + reconstruction (+ online BC medium/hard); nocomm-lfd = MA-GAIL without communication, local
    discriminator; comm-lfd = MA-GAIL through the Discrete(26) comm action with K-means messages added to the
    demos, local discriminator (thesis §5.2); control = ours with an untrained discriminator and no demos."""
    comm_channel: Literal["differentiable", "discrete"] | None = None
    """How the team talks. None: the method's — discrete (a Discrete(26) comm action in the env) for rl and comm-lfd,
    as RL "learns to communicate through the environment" (thesis §5.2); differentiable for the others. rl may
    take the differentiable channel instead; comm-lfd has only the discrete one."""
    preset: Preset = "auto"
    """Thesis hyperparameters per difficulty; auto picks the env's (easy 5×5, medium 10×10, hard 20×20)."""
    iterations: int | None = None
    """PPO iterations (preset: 500 easy, 200 medium/hard)."""
    num_envs: int = 64
    """Env copies stepped together; rollout_steps // num_envs must be a multiple of the segment length."""
    seed: int = 0
    """Seed of everything (env, parameters, sampling)."""
    eval_every: int = 10
    """Evaluate every K iterations (and after the last)."""
    eval_episodes: int = 100
    """Episodes per evaluation (the thesis metric: mean steps per episode)."""
    eval_greedy: bool = False
    """Evaluate with the most likely actions instead of sampled ones."""
    best_metric: Literal["auto", "steps", "return"] = "auto"
    """What picks best.pt: fewest steps per episode, or the highest team return (the env's own reward summed over
    agents and steps). auto: steps on the thesis settings (episodes end when the task is done), return on your own
    envs (on a fixed horizon every episode has the same length)."""
    checkpoint_every: int = 10
    """Write a checkpoint every K iterations (and after the last)."""
    device: Device = "cpu"
    """Where the PPO and discriminator steps run: cpu, cuda (refused without an accelerator), or auto (cuda when
    torch sees one). The simulators, rollouts and evaluations stay on the CPU. Like compile, how a run executes,
    not what it computes: a run may resume on another device (to float rounding, not bit for bit)."""
    precision: Precision = "float32"
    """The matmuls of the PPO minibatch steps (policy, critic, reconstruction, BC): float32, or bfloat16 under
    ``torch.autocast`` (the parameters, gradients, Adam's state, the losses, the rollouts and the discriminator
    stay float32). bfloat16 takes half the time of a medium iteration and a third of a hard one on a CPU with
    AVX512-BF16, and saves nothing on an easy one (docs/performance.md). It changes what a run computes beyond
    float rounding (the rollouts act in float32, so before an update the PPO ratio is 1 only to bfloat16
    rounding); a run resumes in the precision its config names."""
    torch_threads: int = 1
    """torch intra-op threads (1 is fastest for these small models and lets runs share cores)."""
    compile: bool = False
    """torch.compile each PPO minibatch step (loss, backward, clip, Adam) into one program: ~2x faster easy
    iterations after one to a few minutes of compilation per process (worth it from ~100 iterations; needs a C++
    compiler; results differ from eager in the last float bits)."""
    model: ModelConfig = field(default_factory=ModelConfig)
    """Policy and critic."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """Recurrent PPO hyperparameters (segments_per_minibatch unset: the preset's)."""
    imitation: ImitationConfig = field(default_factory=ImitationConfig)
    """Discriminator, reward and auxiliary losses of ours / nocomm-lfd / control (ignored by rl)."""
    channel: ChannelConfig = field(default_factory=ChannelConfig)
    """Constraints of the differentiable channel in training (noise, drop, bits, range, delay; default: perfect)."""
    eval_channel: ChannelConfig = field(default_factory=ChannelConfig)
    """The channel of the evaluations during training (default: perfect; `teamgail eval --channel.*` for others)."""
    demos: str | tuple[str, ...] | None = None
    """Demonstration file (.h5, `teamgail demos` or `teamgail play`), or several mixed (--demos a.h5 b.h5), checked
    against the env; default: generated by the expert (imitation.demo_steps, imitation.demo_seed), cached in the run
    directory."""

    @property
    def difficulty(self) -> Preset:
        """The preset actually used."""
        return cast(Preset, check_env_id(self.env).difficulty) if self.preset == "auto" else self.preset

    @property
    def uses_demos(self) -> bool:
        """The run learns from demonstrations (every imitation method but the control; rl with BC)."""
        spec = method_spec(self.method)
        return spec.needs_demos or (spec.reward == "env" and self.imitation.bc not in (None, "none"))

    @property
    def online_bc_weight(self) -> float:
        """λ2 in effect during online training (0 unless bc is online)."""
        return float(self.imitation.bc_weight or 0.0) if self.imitation.bc == "online" else 0.0


def resolve(cfg: TrainConfig) -> TrainConfig:
    """A fully specified copy of ``cfg``: preset values filled in, every field checked (TeamGailError)."""
    check_env_id(cfg.env)
    for where, value in (
        ("iterations", cfg.iterations),
        ("model.hidden", cfg.model.hidden),
        ("model.critic_hidden", cfg.model.critic_hidden),
        ("imitation.bc_segments", cfg.imitation.bc_segments),
    ):
        if value is not None and value < 1:  # checked here: the preset fill-in below (`x or preset`) would hide a 0
            raise TeamGailError(f"{where} must be a positive integer, got {value}.")
    p, spec = PRESETS[cfg.difficulty], method_spec(cfg.method)
    if cfg.comm_channel is None:  # the baselines talk through the env's comm action (thesis §5.2, DESIGN)
        cfg = dataclasses.replace(cfg, comm_channel=spec.channels[0])
    hidden = cfg.model.hidden or p.hidden
    model = dataclasses.replace(
        cfg.model,
        hidden=hidden,
        comm=cfg.model.comm or ("none" if spec.comm_network == "none" else p.comm),
        critic_hidden=cfg.model.critic_hidden or hidden,  # the one place the critic's default width is decided
    )
    b = cfg.ppo.segments_per_minibatch or p.segments_per_minibatch  # None: the preset's (an explicit 8 stays 8)
    ppo = dataclasses.replace(cfg.ppo, segments_per_minibatch=b)
    imitation = _resolve_imitation(cfg, p, b)
    out = dataclasses.replace(
        cfg,
        best_metric=cfg.best_metric if cfg.best_metric != "auto" else ("return" if is_user_env(cfg.env) else "steps"),
        preset=cfg.difficulty,
        iterations=cfg.iterations or p.iterations,
        model=model,
        ppo=ppo,
        imitation=imitation,
    )
    validate(out)
    return out


def _resolve_imitation(cfg: TrainConfig, p: PresetValues, segments: int) -> ImitationConfig:
    """Method defaults, then presets, for every None field of the imitation config (rl: only its BC fields)."""
    im, spec = cfg.imitation, method_spec(cfg.method)
    with_demos = dataclasses.replace(  # the BC and demonstration fields, alike for every method that uses demos
        im,
        bc_weight=im.bc_weight if im.bc_weight is not None else p.bc_weight,
        bc_segments=im.bc_segments or segments,
        demo_seed=im.demo_seed if im.demo_seed is not None else cfg.seed,
    )
    if spec.reward == "env":
        # rl has no discriminator; only an explicit BC mode (fig. 3 adds online BC to every method) is resolved.
        return im if im.bc in (None, "none") else with_demos
    kind = im.discriminator or spec.discriminator
    return dataclasses.replace(
        with_demos,
        discriminator=kind,
        disc_lr=im.disc_lr if im.disc_lr is not None else (1e-3 if kind == "central" else 1e-5),
        reconstruction=im.reconstruction
        if im.reconstruction is not None
        else (p.reconstruction if spec.reconstruction else 0.0),
        bc=im.bc or (p.bc if spec.preset_bc else "none"),
    )


def validate(cfg: TrainConfig) -> None:
    """Raise a one-sentence TeamGailError for any impossible value."""
    for name in ("iterations", "num_envs", "eval_every", "eval_episodes", "checkpoint_every", "torch_threads"):
        value = getattr(cfg, name)
        if value is not None and value < 1:
            raise TeamGailError(f"{name} must be a positive integer, got {value}.")
    for name in ("hidden", "message_dim", "critic_hidden"):
        value = getattr(cfg.model, name)
        if value is not None and value < 1:
            raise TeamGailError(f"model.{name} must be a positive integer, got {value}.")
    for f in dataclasses.fields(cfg.ppo):
        value = getattr(cfg.ppo, f.name)
        if isinstance(value, float) and not math.isfinite(value):
            raise TeamGailError(f"ppo.{f.name} must be a finite number, got {value}.")
    for name in ("adam_eps", "value_coef", "entropy_coef"):
        if getattr(cfg.ppo, name) < 0:
            raise TeamGailError(f"ppo.{name} must be ≥ 0, got {getattr(cfg.ppo, name)}.")
    if cfg.precision not in PRECISIONS:
        raise TeamGailError(f"precision must be one of {', '.join(PRECISIONS)}, got {cfg.precision!r}.")
    if cfg.device not in DEVICES:  # whether it is present is checked when a run starts (check_device)
        raise TeamGailError(f"device must be one of {', '.join(DEVICES)}, got {cfg.device!r}.")
    check_seed(cfg.seed, "seed")
    spec = method_spec(cfg.method)
    if cfg.comm_channel is not None and cfg.comm_channel not in spec.channels:
        if cfg.comm_channel == "differentiable":  # the method has only the env's comm action
            raise TeamGailError(
                f"method {cfg.method!r} talks only through the {spec.channels[0]} channel; drop comm_channel."
            )
        names = " or ".join(repr(m) for m in methods_with_channel(cfg.comm_channel))
        raise TeamGailError(f"comm_channel {cfg.comm_channel!r} is only available with method {names}.")
    im = cfg.imitation
    shaping = (("grad_penalty", im.grad_penalty != 0), ("disc_replay", im.disc_replay != 1))
    for name, on in (*shaping, ("disc_history", im.disc_history != 1)):
        if on and not spec.trains_discriminator:
            raise TeamGailError(
                f"imitation.{name} shapes how a discriminator trains; method {cfg.method!r} trains none."
            )
    if spec.reward == "env" and cfg.imitation.absorbing:
        raise TeamGailError("imitation.absorbing shapes a discriminator's reward; method 'rl' uses the env's reward.")
    if cfg.imitation.absorbing and not cfg.ppo.gamma < 1:
        raise TeamGailError(f"imitation.absorbing needs ppo.gamma < 1 (s_a loops for ever), got {cfg.ppo.gamma}.")
    if spec.reward == "env" and cfg.demos is not None and not cfg.uses_demos:
        raise TeamGailError(
            "method 'rl' learns from the env's reward and would ignore --demos; add --imitation.bc online "
            "(or pretrain) to clone them as well, or drop --demos."
        )
    if spec.reward != "env" or cfg.uses_demos:
        _validate_imitation(cfg)
    check_channel_use(cfg.channel, cfg.eval_channel, cfg.method, cfg.comm_channel, cfg.model.comm, is_user_env(cfg.env))
    rollout_length(cfg.ppo.rollout_steps, cfg.num_envs, cfg.ppo.segment_length)  # the check the trainer makes


def _validate_imitation(cfg: TrainConfig) -> None:
    """The imitation fields and their combinations with the method and the comm mode."""
    im, comm, spec = cfg.imitation, cfg.model.comm, method_spec(cfg.method)
    for name in ("disc_lr", "pretrain_lr", "reconstruction", "bc_weight", "grad_penalty"):
        value = getattr(im, name)
        if value is not None and (not math.isfinite(value) or value < 0 or (name.endswith("_lr") and value == 0)):
            raise TeamGailError(f"imitation.{name} must be a finite number ≥ 0 (lr > 0), got {value}.")
    for name in (
        "disc_hidden",
        "disc_batch",
        "disc_replay",
        "disc_history",
        "reverse_hidden",
        "bc_segments",
        "pretrain_epochs",
        "demo_steps",
    ):
        value = getattr(im, name)
        if value is not None and value < 1:
            raise TeamGailError(f"imitation.{name} must be a positive integer, got {value}.")
    if im.demo_seed is not None and im.demo_seed < 0:
        raise TeamGailError(f"imitation.demo_seed must be ≥ 0, got {im.demo_seed}.")
    if spec.comm_network == "required" and comm == "none":
        raise TeamGailError("method 'ours' learns a differentiable channel; use method 'nocomm-lfd' for comm 'none'.")
    if spec.comm_network == "none" and comm not in (None, "none"):
        raise TeamGailError(
            f"method {cfg.method!r} has no communication network; drop model.comm {comm!r} or use 'ours'."
        )
    if (im.reconstruction or 0.0) > 0 and comm == "none":
        raise TeamGailError("reconstruction (imitation.reconstruction > 0) needs a comm channel; set it to 0.")
    if spec.fixed_discriminator and im.discriminator not in (None, spec.discriminator):
        raise TeamGailError(
            f"method {cfg.method!r} uses an untrained {spec.discriminator} discriminator; drop imitation.discriminator."
        )
    given = cfg.demos is not None or im.bc not in (None, "none")
    if spec.reward == "discriminator" and not spec.needs_demos and given:
        raise TeamGailError(f"method {cfg.method!r} uses no demonstrations; drop --demos and imitation.bc.")


def load_config(path: Path) -> TrainConfig:
    """Read a config.json written by a run (TeamGailError when missing, unreadable or malformed)."""
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise TeamGailError(f"cannot read config {path}: {getattr(err, 'strerror', None) or err}.") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise TeamGailError(f"config {path} is not valid JSON ({err.msg} at line {err.lineno}).") from None
    except (ValueError, RecursionError) as err:  # an integer of > 4300 digits; nesting deeper than the stack
        raise TeamGailError(f"config {path} is not a usable JSON document ({type(err).__name__}).") from None
    cfg = from_dict(TrainConfig, data, where=str(path))
    validate(cfg)
    return cfg
