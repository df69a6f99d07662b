"""Layer 2, model: graph operations, attention, the model family, losses, sampling, weights.

Modules: ``graph`` (degree-normalised graph ops), ``attention`` (masked multi-head attention
graphs), ``network`` (``TrajectoryModel``: Social-STGCNN and the KAGT variants), ``sampling``
(trajectories from the predicted Gaussians; the ``SAMPLERS`` registry), ``losses`` (NLL,
MMD), ``weights`` (the released Social-STGCNN importer), ``rng`` (random draws and the
PyTorch-style initialisers, fast to compile). Imports ``kagt_jax.config`` only.
"""

from kagt_jax.model.losses import gaussian_nll, mmd_loss, nll_loss, total_loss
from kagt_jax.model.network import (
    MaskedBatchNorm,
    TrajectoryModel,
    gaussian_params,
    init_variables,
)
from kagt_jax.model.sampling import SAMPLERS, sample_trajectories
from kagt_jax.model.weights import WeightsError, load_social_stgcnn, released_source

__all__ = ["gaussian_nll", "mmd_loss", "nll_loss", "total_loss", "MaskedBatchNorm",
           "TrajectoryModel", "gaussian_params", "init_variables", "SAMPLERS",
           "sample_trajectories", "WeightsError", "load_social_stgcnn", "released_source"]
