"""Configuration of the VAE that turns a 160x80 camera frame into the agent's latent (Table 1)."""

from dataclasses import dataclass
from enum import Enum

from curla_agent.errors import ConfigError
from curla_sim.configtools import coerce_fields, config_from_dict, config_to_dict


class Target(Enum):
    """What the decoder reconstructs from the latent."""

    RGB = 'rgb'
    """The camera frame itself, Bernoulli (BCE) per channel value: the paper (Table 1)."""
    SEGMENTATION = 'segmentation'
    """The simulator's class-id mask, K class logits with per-pixel cross-entropy (ours; the
    reference code reconstructs the mask as one channel of class ids with BCE)."""


@dataclass(frozen=True)
class VAEConfig:
    """Model, loss and training settings; defaults are the paper's Table 1 where it gives one."""

    z_dim: int = 64
    """Latent size z_dim (Table 1: 64)."""
    image_height: int = 80
    """Input rows (section 3.1: 160x80 RGB camera frames)."""
    image_width: int = 160
    """Input columns (section 3.1: 160x80 RGB camera frames)."""
    filters: tuple[int, ...] = (32, 64, 128, 256)
    """Encoder conv filters (Table 1 'CNN', the architecture of Vergara 2019: 32/64/128/256)."""
    kernel_size: int = 4
    """Conv kernel of every encoder / decoder layer (Vergara 2019 architecture: 4)."""
    stride: int = 2
    """Conv stride of every encoder / decoder layer (Vergara 2019 architecture: 2)."""
    learning_rate: float = 1e-4
    """Adam learning rate alpha (Table 1: 1e-4)."""
    beta: float = 1.0
    """Weight of the KL term in the ELBO (Table 1: beta = 1)."""
    batch_size: int = 100
    """Minibatch size N (Table 1: 100)."""
    target: Target = Target.RGB
    """Reconstruction target: RGB with BCE (Table 1 'Loss: BCE') or segmentation with CE (ours)."""
    num_classes: int = 6
    """Classes K of the segmentation target (curla_sim.world.SegClass; ours, not in the paper)."""
    max_epochs: int = 50
    """Cap on training epochs (not in the paper; early stopping usually ends sooner)."""
    patience: int = 5
    """Early stopping: epochs without a better validation loss before stopping (not in paper)."""
    min_delta: float = 0.0
    """Early stopping: improvement (loss units per image) that counts as better (not in paper)."""
    seed: int = 0
    """Seed of initialisation, shuffling and the reparameterisation noise (not in paper)."""
    num_threads: int = 2
    """Torch CPU threads for training: 2 on a 2-core box, never more (docs/vae.md)."""

    def __post_init__(self):
        coerce_fields(self)
        object.__setattr__(self, 'filters', tuple(int(f) for f in self.filters))
        checks = {
            'z_dim': self.z_dim >= 1,
            'image_height': self.image_height >= 1,
            'image_width': self.image_width >= 1,
            'filters': len(self.filters) >= 1 and min(self.filters) >= 1,
            'kernel_size': self.kernel_size >= 1,
            'stride': self.stride >= 1,
            'learning_rate': self.learning_rate > 0,
            'beta': self.beta >= 0,
            'batch_size': self.batch_size >= 1,
            'num_classes': self.num_classes >= 2,
            'max_epochs': self.max_epochs >= 1,
            'patience': self.patience >= 1,
            'num_threads': self.num_threads >= 1,
        }
        bad = [name for name, ok in checks.items() if not ok]
        if bad:
            raise ConfigError(
                f'invalid VAEConfig field(s) {bad}: sizes, counts and the learning rate must be '
                f'positive, beta >= 0, num_classes >= 2'
            )

    @property
    def out_channels(self) -> int:
        """Decoder output channels: 3 Bernoulli logits (RGB) or K class logits (segmentation)."""
        return 3 if self.target is Target.RGB else self.num_classes

    def to_dict(self) -> dict:
        """Plain JSON / weights_only-safe values (the Enum becomes its name)."""
        out = config_to_dict(self)
        out['filters'] = list(self.filters)
        return out

    @classmethod
    def from_dict(cls, values: dict) -> 'VAEConfig':
        """Inverse of `to_dict`; unknown keys are an error that lists the valid ones."""
        return config_from_dict(cls, values)
