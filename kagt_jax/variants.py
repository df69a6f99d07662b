"""The model variants (Table 4's ablation), declared once: ``VARIANTS``.

Each declares its spatial graph (``"kernel"``: Social-STGCNN's fixed kernel; ``"attention"``:
the multi-head attention graph; ``None``: no spatial graph) and whether it has the temporal
attention graph. ``kagt_jax.model.network.TrajectoryModel`` builds from these fields; the
config validation, the CLIs' choices and the report read the names and labels from here.
``pack_widths``: the row widths its packed micro-batches use by default (``train.packing =
"rows"``): narrow rows for a spatial attention, whose cost per slot grows with the row's
width, wide ones otherwise (fewer micro-batches); measured, docs/decisions.md, "Packed rows".
"""

from __future__ import annotations

from kagt_jax.registry import Registry

VARIANTS = Registry("model variant")
NARROW = (16, 24, 32, 40, 48, 56, 64)
WIDE = (64,)
VARIANTS.register("base", label="Base (Social-STGCNN)", spatial="kernel", temporal=False,
                  pack_widths=WIDE)
VARIANTS.register("s_graph", label="S-Graph", spatial="attention", temporal=False,
                  pack_widths=NARROW)
VARIANTS.register("t_graph", label="T-Graph", spatial=None, temporal=True, pack_widths=WIDE)
VARIANTS.register("st_graph", label="ST-Graph (KAGT)", spatial="attention", temporal=True,
                  pack_widths=NARROW)
