"""Contact datasets: the paper's pose sampling, sharded generation with resume, loading."""

from .dataset import (OUTPUT_COLUMNS, Dataset, concat_datasets, generate_dataset, load_dataset,
                      summarize)
from .sampling import INPUTS, SAMPLER_VERSION, pb_bounds, pp_bounds, sample_pb, sample_pp

__all__ = ["Dataset", "concat_datasets", "generate_dataset", "load_dataset", "summarize", "OUTPUT_COLUMNS", "INPUTS",
           "SAMPLER_VERSION", "pp_bounds", "pb_bounds", "sample_pp", "sample_pb"]
