"""Layer 1, data: trajectory files, their windows, splits, batches and data reports.

Modules (each imports only ``kagt_jax.config`` and the modules listed before it):
``readers`` (file formats), ``windows`` (20-frame windows of a file), ``layout`` (data
roots, scene and split folders), ``split`` (``Split``: the padded windows of a split),
``report`` (the data report), ``loading`` (``load_split``/``load_files`` and the cache),
``batching`` (batches and epoch plans). This ``__init__`` names the public API.
"""

from kagt_jax.data.batching import (
    Batch,
    IIDStep,
    bucket_size,
    bucket_sizes,
    eval_plan,
    iid_plan,
    make_batch,
    train_plan,
)
from kagt_jax.data.layout import (
    SPLITS,
    TRAJECTORY_SUFFIXES,
    collect_files,
    default_data_root,
    resolve_data_root,
    resolve_scenes,
    scene_names,
    split_files,
)
from kagt_jax.data.loading import CACHE_VERSION, load_files, load_split, report_text
from kagt_jax.data.readers import (
    COLUMN_NAMES,
    DataError,
    DataWarning,
    parse_trajectory_text,
    read_trajectory_file,
)
from kagt_jax.data.report import format_report, report_files, report_paths, summary_line
from kagt_jax.data.split import Split
from kagt_jax.data.windows import window_file, windows_from_rows

__all__ = [
    "Batch", "IIDStep", "bucket_size", "bucket_sizes", "eval_plan", "iid_plan", "make_batch",
    "train_plan", "SPLITS", "TRAJECTORY_SUFFIXES", "collect_files", "default_data_root",
    "resolve_data_root", "resolve_scenes", "scene_names", "split_files", "CACHE_VERSION",
    "load_files", "load_split", "report_text", "COLUMN_NAMES", "DataError", "DataWarning",
    "parse_trajectory_text", "read_trajectory_file", "format_report", "report_files",
    "report_paths", "summary_line", "Split", "window_file", "windows_from_rows",
]
