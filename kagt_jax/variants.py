"""The model variants (Table 4's ablation), declared once: ``VARIANTS``.

Each declares its spatial graph (``"kernel"``: Social-STGCNN's fixed kernel; ``"attention"``:
the multi-head attention graph; ``None``: no spatial graph) and whether it has the temporal
attention graph. ``kagt_jax.model.network.TrajectoryModel`` builds from these fields; the
config validation, the CLIs' choices and the report read the names and labels from here.
"""

from __future__ import annotations

from kagt_jax.registry import Registry

VARIANTS = Registry("model variant")
VARIANTS.register("base", label="Base (Social-STGCNN)", spatial="kernel", temporal=False)
VARIANTS.register("s_graph", label="S-Graph", spatial="attention", temporal=False)
VARIANTS.register("t_graph", label="T-Graph", spatial=None, temporal=True)
VARIANTS.register("st_graph", label="ST-Graph (KAGT)", spatial="attention", temporal=True)
