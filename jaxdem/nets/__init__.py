"""Neural contact models (Flax nnx): featurisation, MLPs, training, evaluation, checkpoints."""

from .bundle import ContactNets, available_pretrained, detecting_by_hull, load_nets, pretrained
from .features import direction_table, lookup, pair_features, plane_features
from .model import ContactNet, NetConfig, default_configs
from .training import TrainConfig, evaluate, features, features_targets, train

__all__ = ["ContactNets", "ContactNet", "NetConfig", "TrainConfig",
           "available_pretrained", "default_configs", "direction_table", "lookup", "evaluate", "features", "features_targets",
           "load_nets", "pair_features", "plane_features", "pretrained", "train"]
