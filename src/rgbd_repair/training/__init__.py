"""Training: the configuration, losses, validators, the loop, and adapting a network to a camera's own frames."""

from .config import TrainConfig, load_config
from .loop import train
from .validators import CompletionValidator

__all__ = ['TrainConfig', 'load_config', 'train', 'CompletionValidator']
