"""The named pretrained models (``--weights NAME[:SCENE]``), declared once: what each name
serves (its variant, alpha and reading tag, whether its samples are a learned set and paired),
read by ``kagt_jax.evaluation.sources`` (which picks and loads the runs) and by the CLIs' help
without importing jax.
"""

from __future__ import annotations

from kagt_jax.registry import Registry

STUDY_SEEDS = (0, 1, 2)  # the study's seeds (other seeds of some scenes are parity runs)
# ``NAME:all``: the model trained on all five scenes' training files (the data scene
# ALL_SCENE of the bundled root pools their train/ and val/ files, no test/), for data from
# elsewhere; its reading tag is the entry's ``all_tag`` (docs/decisions.md, "One model for
# new places"). Scoring it on an ETH/UCY test file scores data it trained on.
ALL, ALL_SCENE = "all", "eth_ucy"
PRETRAINED = Registry("pretrained model")
PRETRAINED.register("base", label="Base (Social-STGCNN), trained here", variant="base",
                    alpha=0.0, tag=None, sample_set=False, paired=False)
# The KAGT reading the screening chose (docs/decisions.md, "KAGT readings"; today's
# ModelConfig defaults) is READING; its committed runs (bin/study.py --chosen) are the run
# folders of tag _CHOSEN. A plain name ("kagt") serves them; "<name>_study" the committed
# study's reading (untagged folders).
# ``sample_set``: the model's samples are its runs' learned sets (ranked by their val ADE);
# ``paired``: those samples paired across pedestrians (``SetConfig.assign``).
READING = "rb"
_CHOSEN = "rb_tables"
# ``all_tag``: the tag of its all-scenes run (``NAME:all``): the reading with rotation / flip
# augmentation, chosen on the pooled val split (docs/decisions.md, "One model for new places")
ALL_TAG = "rbrf"
PRETRAINED.register("kagt", label=f"KAGT (ST-Graph, alpha 0.3), reading {READING}",
                    variant="st_graph", alpha=0.3, tag=_CHOSEN, sample_set=False, paired=False,
                    all_tag=ALL_TAG)
PRETRAINED.register("s_graph", label=f"S-Graph, alpha 0.3, reading {READING}",
                    variant="s_graph", alpha=0.3, tag=_CHOSEN, sample_set=False, paired=False)
PRETRAINED.register("t_graph", label=f"T-Graph, alpha 0.3, reading {READING}",
                    variant="t_graph", alpha=0.3, tag=_CHOSEN, sample_set=False, paired=False)
# The forecaster (docs/decisions.md, "A forecaster worth using"): KAGT rb with its learned
# sample set (kagt_jax.model.sample_set), each scene's seed chosen by the set's validation
# best-of-20 ADE (sample_set.json), its samples paired across pedestrians (rule 5 of
# docs/decisions.md chose it on validation).
PRETRAINED.register("kagt_plus", label=f"KAGT (reading {READING}) + learned sample set",
                    variant="st_graph", alpha=0.3, tag=_CHOSEN, sample_set=True, paired=True,
                    all_tag=ALL_TAG)
for _v, _name in (("st_graph", "kagt"), ("s_graph", "s_graph"), ("t_graph", "t_graph")):
    PRETRAINED.register(f"{_name}_study", label=f"{_name}, alpha 0.3, the committed study's "
                        "reading", variant=_v, alpha=0.3, tag=None, sample_set=False,
                        paired=False)
# Old names, still accepted with a one-line notice: "<name>_rb" is "<name>" (one scheme: a
# plain name is the default reading, "_study" the study's; README, "Pretrained models").
ALIASES = {f"{n}_{READING}": n for n in ("kagt", "s_graph", "t_graph")}
