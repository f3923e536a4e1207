"""PPO hyperparameters: the paper's Table 2 values as defaults."""

from dataclasses import dataclass
from enum import Enum

from curla_sim.configtools import check, coerce_fields


class ActionDistribution(Enum):
    """What the policy samples and how the env gets it (`PPOConfig.action_distribution`)."""

    CLIPPED = 'clipped'
    """The reference: a tanh-mapped mean, the env gets clip(raw)."""
    SQUASHED = 'squashed'
    """Ours, an option: an unbounded mean, the env gets the box mapped through tanh(raw)."""
    LINEAR = 'linear'
    """SB3's and CleanRL's: an unbounded linear mean, the env gets clip(raw)."""
    BETA = 'beta'
    """Chou et al. 2017: raw x ~ Beta(alpha, beta) on (0, 1), the env gets low + x (high - low)."""


class WeightInit(Enum):
    """How the policy and value networks start (`PPOConfig.weight_init`)."""

    REFERENCE = 'reference'
    """Glorot-uniform layers, zero biases, a mean layer of variance mean_init_scale / fan_in."""
    ORTHOGONAL = 'orthogonal'
    """SB3's and CleanRL's: orthogonal layers, gain sqrt(2); mean layer 0.01, value layer 1."""


class AdvantageNorm(Enum):
    """Over what advantages are normalised to zero mean, unit std."""

    ROLLOUT = 'rollout'
    """The whole rollout (the reference code)."""
    MINIBATCH = 'minibatch'
    """Each minibatch (SB3 and CleanRL)."""
    NONE = 'none'
    """Not at all."""


@dataclass(frozen=True)
class PPOConfig:
    """PPO-Clip settings of the CuRLA agent (paper sec 3.1, Table 2)."""

    batch_size: int = 32
    """Minibatch size M (Table 2)."""
    entropy_coef: float = 0.01
    """Entropy loss scale beta (Table 2)."""
    gae_lambda: float = 0.95
    """GAE parameter lambda (Table 2)."""
    initial_std: float = 0.4
    """Initial noise sigma_init of the Gaussian policy: the log-std starts at its log (Table 2:
    0.4; the authors' code as run starts at log(1.0): agent parameter `initial_std: 1.0`).
    Unused by 'beta', which has no log-std."""
    epochs: int = 3
    """Epochs K over each rollout (Table 2)."""
    gamma: float = 0.99
    """Discount gamma (Table 2)."""
    value_coef: float = 1.0
    """Value loss scale alpha (Table 2)."""
    lr: float = 1e-4
    """Adam learning rate (Table 2)."""
    lr_anneal_steps: int = 0
    """> 0: the learning rate falls linearly from `lr` to 0 over this many transitions
    (the learner's n_transitions at each update; CleanRL's anneal_lr, SB3's linear
    schedule over a run's budget) and stays at 0 after; 0 = constant, as in Table 2."""
    clip_eps: float = 0.2
    """PPO-Clip parameter epsilon (Table 2, eq 11)."""
    horizon: int = 128
    """Horizon T: transitions per rollout, one update each (Table 2)."""
    z_dim: int = 64
    """Feature vector size before the measurements: the VAE latent z_dim (Table 1)."""
    n_measurements: int = 3
    """Measurements appended to the latent: steer, throttle, speed (sec 3.1, Fig 3)."""
    obs_stack: int = 1
    """The policy input is the last `obs_stack` observations (latent + measurements), the
    newest first; an episode's first steps repeat its step 0. 1 = the paper's single
    observation. Not in the reference: a short frame stack (DQN's, SB3's VecFrameStack),
    so that the input shows how the road and the car's own commands are changing."""
    action_low: tuple[float, ...] = (-1.0, 0.0)
    """Lower bound per action: steer -1, pedal 0 (sec 3.1: throttle only). A pedal bound
    below 0 lets the agent brake (`Control.from_action`; the sim's use_brake on)."""
    action_high: tuple[float, ...] = (1.0, 1.0)
    """Upper bound per action: steer 1, throttle 1 (sec 3.1)."""
    pi_hidden: tuple[int, ...] = (500, 300)
    """Policy MLP hidden sizes, ReLU (reference code of Vergara 2019, cited in sec 3.1)."""
    vf_hidden: tuple[int, ...] = (500, 300)
    """Value MLP hidden sizes, ReLU (reference code of Vergara 2019)."""
    mean_init_scale: float = 0.1
    """Variance scale of the mean layer's initial weights (reference code); with 'beta' the
    layer of (h_alpha, h_beta)."""
    max_grad_norm: float = 0.0
    """Global gradient-norm clip; 0 disables it, as in the reference code."""
    eval_expected_action: bool = True
    """Evaluation acts with E[clip(a)], the mean of the clipped Gaussian actually executed;
    False = clip(mean), the reference. The clipped mean can sit at a bound while the samples
    drive (measured: mean throttle 0.002, a parked car; docs/results/long-curla.md). With
    'beta' both are the box-mapped Beta mean, which is E[a] exactly: the flag changes nothing."""
    action_distribution: ActionDistribution = ActionDistribution.CLIPPED
    """'clipped' (the reference): raw ~ N(mean, std) with a tanh-mapped mean, the env gets
    clip(raw). 'squashed' (ours, an option): raw ~ N(mu, std) with an unbounded mu, the env
    gets the box mapped through tanh(raw), and evaluation acts with tanh(mu), the median of
    what training samples, so acting and sampling cannot drift apart. The tanh Jacobian
    depends on raw alone, so PPO's ratio is the Gaussian one of raw in both cases.
    'linear' (SB3's and CleanRL's): raw ~ N(mu, std) with an unbounded linear mu, the env
    gets clip(raw), evaluation as 'clipped'; with a mean layer starting near 0 the
    throttle starts near its low bound, where the tanh-mapped mean starts mid-box.
    'beta' (Chou et al. 2017, an option): raw x ~ Beta(alpha, beta) per action on (0, 1),
    alpha = 1 + softplus(h_alpha) and beta = 1 + softplus(h_beta) from a head of
    2 * action_dim outputs, the env gets low + x * (high - low) with no clipping, and
    evaluation acts with the box-mapped mean alpha / (alpha + beta), E[a] exactly. Its
    density is unimodal and inside the box, so no mean can sink below a bound with every
    sample clipped to it; a head near 0 starts at alpha = beta = 1 + ln 2 (mid-box), and
    the spread is state-dependent (no log-std, initial_std unused)."""
    weight_init: WeightInit = WeightInit.REFERENCE
    """'reference': Glorot-uniform layers, zero biases, the mean layer drawn with variance
    mean_init_scale / fan_in (the reference code's TF1 defaults). 'orthogonal' (SB3 and
    CleanRL): orthogonal layers with gain sqrt(2), the mean layer with gain 0.01 and the
    value layer with gain 1, zero biases. With 'beta' the mean layer is the (h_alpha,
    h_beta) layer: both start near 0, so alpha and beta start near 1 + ln 2."""
    seed: int = 0
    """Seed of weight init, action sampling and minibatch shuffling (ours)."""
    advantage_norm: AdvantageNorm = AdvantageNorm.ROLLOUT
    """Advantages normalised to zero mean, unit std over the whole rollout ('rollout', the
    reference code), over each minibatch ('minibatch', SB3 and CleanRL), or not ('none')."""
    adam_eps: float = 1e-8
    """Adam's epsilon (the reference code's TF default 1e-8; SB3 and CleanRL use 1e-5)."""
    bound_coef: float = 0.0
    """Weight of a penalty on the linear mean outside the action box: bound_coef times the
    mean over a minibatch of the squared distance of each mean component beyond [low,
    high] (rl_games' bounds loss; not in the reference; 'linear' only). Where the mean
    has left the box every sample clips to the same bound, so no sample says that the
    other side pays and nothing brings the mean back: the screened car parked for good."""
    eval_ema: float = 0.0
    """> 0: evaluation acts with an exponential moving average of the networks' weights,
    ema <- eval_ema * ema + (1 - eval_ema) * weights after every update (Polyak averaging;
    not in the reference). Training samples from the learned networks as before. The
    average is what a checkpoint's policy part holds (`curla eval`, `export_policy`,
    `best.pt`), so every evaluation sees the same policy. 0 = off: evaluation acts with the
    learned networks, as in the reference."""
    anchor_coef: float = 0.0
    """> 0: from the curriculum's stage 2 on, the loss adds anchor_coef times the mean over
    a minibatch of KL(pi_anchor(.|s) || pi(.|s)) (summed over the action's components),
    with pi_anchor a frozen copy of the policy at the start of stage 2: the evaluated
    policy (the moving average with `eval_ema`) when the agent is first told of stage 2
    (`OnlineAgent.set_stage`), e.g. at the switch, or at the resume of a stage-1 run
    continued into stage 2. Checkpoints keep it. It pulls the policy back toward what
    stage 1 learned, on the states it now visits (not in the reference). 0 = off."""
    sde_sample_freq: int = 0
    """0 = a fresh Gaussian noise every step (the reference). k >= 1: generalized
    state-dependent exploration (gSDE, Raffin, Kober and Stulp, CoRL 2021; SB3's `use_sde` with
    `sde_sample_freq=k`; not in the reference): a step's noise is h(s) theta, with h(s) the
    policy's last hidden layer (no gradient flows into it from the noise) and theta a
    (hidden, action_dim) matrix of N(0, sigma_ij^2) entries, drawn anew every k sampled
    steps of a rollout worker and after every update. So pi(a | s) = N(mean(s),
    h(s)^2 @ sigma^2): the noise changes smoothly with the state instead of jittering step
    to step, and evaluation's E[clip(a)] uses that state-dependent spread. log_std is the
    (hidden, action_dim) matrix log sigma, every entry starting at log(initial_std) (SB3's
    log_std_init; a step's spread is then about initial_std * |h(s)|). Gaussian
    distributions only."""

    def __post_init__(self):
        coerce_fields(self)
        check(PPOConfig, (
            (self.batch_size >= 1, f'batch_size must be >= 1, got {self.batch_size}'),
            (self.horizon >= 1, f'horizon must be >= 1, got {self.horizon}'),
            (self.epochs >= 1, f'epochs must be >= 1, got {self.epochs}'),
            (0.0 <= self.gamma <= 1.0, f'gamma must be in [0, 1], got {self.gamma}'),
            (0.0 <= self.gae_lambda <= 1.0,
             f'gae_lambda must be in [0, 1], got {self.gae_lambda}'),
            (self.clip_eps > 0.0, f'clip_eps must be > 0, got {self.clip_eps}'),
            (self.lr > 0.0, f'lr must be > 0, got {self.lr}'),
            (self.lr_anneal_steps >= 0,
             f'lr_anneal_steps must be >= 0 (0 = constant), got {self.lr_anneal_steps}'),
            (self.initial_std > 0.0, f'initial_std must be > 0, got {self.initial_std}'),
            (self.entropy_coef >= 0.0, f'entropy_coef must be >= 0, got {self.entropy_coef}'),
            (self.value_coef >= 0.0, f'value_coef must be >= 0, got {self.value_coef}'),
            (self.max_grad_norm >= 0.0,
             f'max_grad_norm must be >= 0 (0 = off), got {self.max_grad_norm}'),
            (self.obs_stack >= 1, f'obs_stack must be >= 1, got {self.obs_stack}'),
            (self.z_dim >= 0 and self.n_measurements >= 0 and self.obs_dim >= 1,
             f'z_dim + n_measurements must be >= 1, got {self.z_dim} + {self.n_measurements}'),
            (len(self.action_low) == len(self.action_high) >= 1,
             f'action_low and action_high must have the same length >= 1, got '
             f'{self.action_low} and {self.action_high}'),
            (all(lo < hi for lo, hi in zip(self.action_low, self.action_high, strict=False)),
             f'every action_low must be < action_high, got {self.action_low} '
             f'and {self.action_high}'),
            (self.adam_eps > 0.0, f'adam_eps must be > 0, got {self.adam_eps}'),
            (self.bound_coef >= 0.0, f'bound_coef must be >= 0, got {self.bound_coef}'),
            (self.anchor_coef >= 0.0,
             f'anchor_coef must be >= 0 (0 = off), got {self.anchor_coef}'),
            (0.0 <= self.eval_ema < 1.0,
             f'eval_ema must be in [0, 1) (0 = off), got {self.eval_ema}'),
            (self.sde_sample_freq >= 0,
             f'sde_sample_freq must be >= 0 (0 = off), got {self.sde_sample_freq}'),
            (self.sde_sample_freq == 0 or self.action_distribution is not ActionDistribution.BETA,
             "sde_sample_freq needs a Gaussian policy; 'beta' has no noise matrix"),
            (self.bound_coef == 0.0 or self.action_distribution is ActionDistribution.LINEAR,
             f'bound_coef applies to the linear mean only, not to '
             f'{self.action_distribution.value!r} (its mean cannot leave the box, or it is '
             'not in action units)'),
            (len(self.pi_hidden) >= 1 and len(self.vf_hidden) >= 1
             and min(self.pi_hidden + self.vf_hidden) >= 1,
             f'pi_hidden and vf_hidden need >= 1 layer of >= 1 unit, got {self.pi_hidden} '
             f'and {self.vf_hidden}'),
        ))

    @property
    def obs_dim(self) -> int:
        """Size of the policy input: latent plus measurements, `obs_stack` times."""
        return (self.z_dim + self.n_measurements) * self.obs_stack

    @property
    def sde(self) -> bool:
        """The policy explores with gSDE (`sde_sample_freq` > 0)."""
        return self.sde_sample_freq > 0

    @property
    def action_dim(self) -> int:
        """Number of action components."""
        return len(self.action_low)
