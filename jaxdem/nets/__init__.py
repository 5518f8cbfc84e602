"""Neural contact models (Flax nnx): featurisation, MLPs, training, evaluation, checkpoints."""

from .bundle import ContactNets, available_pretrained, load_nets, pretrained
from .model import ContactNet, NetConfig, default_configs, pair_features, plane_features
from .training import TrainConfig, evaluate, features_targets, train

__all__ = ["ContactNets", "available_pretrained", "load_nets", "pretrained", "ContactNet", "NetConfig", "TrainConfig", "default_configs", "evaluate",
           "features_targets", "pair_features", "plane_features", "train"]
