"""Neural contact models (Flax nnx): featurisation, MLPs, training, evaluation, checkpoints."""

from .bundle import ContactNets, available_pretrained, load_nets, pretrained
from .model import ContactNet, MeshGeometry, NetConfig, default_configs, pair_features, plane_features
from .training import TrainConfig, evaluate, features, features_targets, train

__all__ = ["ContactNets", "ContactNet", "MeshGeometry", "NetConfig", "TrainConfig",
           "available_pretrained", "default_configs", "evaluate", "features", "features_targets",
           "load_nets", "pair_features", "plane_features", "pretrained", "train"]
