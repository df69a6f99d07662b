"""The paper's tables (its published numbers) and the runs of this repo that reproduce them.

Numbers: ``../shared/paper/kagt_itsc2023.tex``, Tables I-IV, ADE/FDE in metres, per-agent
best of 20 (the paper's protocol). ``STUDY`` names the seven configurations of the
reproduction study (issue 8) and ``TABLES`` which table needs which; ``study_specs`` lists
their runs in the order the study trains them (the most important numbers first).
"""

from __future__ import annotations

from collections.abc import Sequence

from kagt_jax.config import SCENES
from kagt_jax.names import RunName
from kagt_jax.training.queue import RunSpec
from kagt_repro.readings import DEFAULT_READING, LEGACY_TRAIN, reading_fields, tables_tag

# Table I: (ADE, FDE) per scene and AVG; "Var" the paper's column (population variance).
TABLE1 = {
    "Linear": {"eth": (1.33, 2.94), "hotel": (0.39, 0.72), "univ": (0.82, 1.59),
               "zara1": (0.62, 1.21), "zara2": (0.77, 1.48), "avg": (0.79, 1.59),
               "var": (0.096, 0.547)},
    "S-LSTM": {"eth": (1.09, 2.35), "hotel": (0.79, 1.76), "univ": (0.67, 1.40),
               "zara1": (0.47, 1.00), "zara2": (0.56, 1.17), "avg": (0.72, 1.54),
               "var": (0.046, 0.231)},
    "S-GAN": {"eth": (0.87, 1.62), "hotel": (0.67, 1.37), "univ": (0.76, 1.52),
              "zara1": (0.35, 0.68), "zara2": (0.42, 0.84), "avg": (0.61, 1.21),
              "var": (0.0394, 0.142)},
    "GAT": {"eth": (0.68, 1.29), "hotel": (0.68, 1.40), "univ": (0.57, 1.29),
            "zara1": (0.29, 0.60), "zara2": (0.37, 0.75), "avg": (0.52, 1.07),
            "var": (0.0394, 0.142)},
    "S-STGCNN (Base)": {"eth": (0.64, 1.11), "hotel": (0.49, 0.85), "univ": (0.44, 0.79),
                        "zara1": (0.34, 0.53), "zara2": (0.30, 0.48), "avg": (0.44, 0.75),
                        "var": (0.0144, 0.0524)},
    "KAGT (Proposed)": {"eth": (0.60, 1.11), "hotel": (0.37, 0.58), "univ": (0.47, 0.80),
                        "zara1": (0.33, 0.52), "zara2": (0.29, 0.55), "avg": (0.41, 0.71),
                        "var": (0.0119, 0.0492)},
}
# Table II: (Var(ADE), Var(FDE)) per scene, AVG and VarAll.
TABLE2 = {
    "S-GAN": {"eth": (0.76, 1.79), "hotel": (0.40, 1.06), "univ": (0.39, 0.80),
              "zara1": (0.15, 0.36), "zara2": (0.21, 0.53), "avg": (0.382, 0.908),
              "var_all": (0.36, 0.79)},
    "S-STGCNN (Base)": {"eth": (0.4569, 1.7875), "hotel": (0.1565, 0.7170),
                        "univ": (0.167, 0.7981), "zara1": (0.0734, 0.4074),
                        "zara2": (0.0925, 0.4907), "avg": (0.1893, 0.8401),
                        "var_all": (0.161, 0.885)},
    "KAGT (Proposed)": {"eth": (0.4097, 1.54226), "hotel": (0.1626, 0.8384),
                        "univ": (0.1633, 0.785), "zara1": (0.0818, 0.4464),
                        "zara2": (0.0984, 0.5068), "avg": (0.1811, 0.8238),
                        "var_all": (0.1545, 0.8613)},
}
# Table III (alpha) and Table IV (ablation), keyed by this repo's configuration names.
TABLE3 = {
    "base": {"eth": (0.64, 1.11), "hotel": (0.49, 0.85), "univ": (0.44, 0.79),
             "zara1": (0.34, 0.53), "zara2": (0.30, 0.48), "avg": (0.44, 0.75)},
    "st_graph-a0.1": {"eth": (0.55, 1.29), "hotel": (0.45, 0.73), "univ": (0.48, 0.87),
                      "zara1": (0.31, 0.62), "zara2": (0.39, 0.59), "avg": (0.43, 0.82)},
    "st_graph-a0.3": {"eth": (0.60, 1.11), "hotel": (0.37, 0.58), "univ": (0.47, 0.80),
                      "zara1": (0.33, 0.52), "zara2": (0.29, 0.55), "avg": (0.41, 0.72)},
    "st_graph-a0.5": {"eth": (0.64, 1.23), "hotel": (0.40, 0.63), "univ": (0.46, 0.74),
                      "zara1": (0.37, 0.55), "zara2": (0.34, 0.54), "avg": (0.44, 0.73)},
}
TABLE4 = {
    "base": TABLE3["base"],
    "s_graph-a0.3": {"eth": (0.49, 1.09), "hotel": (0.36, 0.75), "univ": (0.50, 0.76),
                     "zara1": (0.40, 0.52), "zara2": (0.44, 0.58), "avg": (0.44, 0.73)},
    "t_graph-a0.3": {"eth": (0.63, 1.23), "hotel": (0.39, 0.61), "univ": (0.59, 0.81),
                     "zara1": (0.33, 0.60), "zara2": (0.24, 0.56), "avg": (0.43, 0.76)},
    "st_graph-a0.3": TABLE3["st_graph-a0.3"],
}
# The paper's claims that the study checks (its Table I and its text).
CLAIMS = {
    "kagt_beats_base": "KAGT (st_graph, alpha 0.3) beats the Base on average "
                       "(the paper: ADE -7%, FDE -5%)",
    "alpha_0.3_best": "alpha = 0.3 is the best of 0.1, 0.3 and 0.5",
    "st_beats_s_and_t": "ST-Graph beats S-Graph and T-Graph alone",
}

# configuration name -> (config file, alpha or None for the file's own)
STUDY = {
    "base": ("configs/base.toml", None),
    "st_graph-a0.3": ("configs/kagt.toml", 0.3),
    "st_graph-a0.1": ("configs/kagt.toml", 0.1),
    "st_graph-a0.5": ("configs/kagt.toml", 0.5),
    "st_graph-a0": ("configs/kagt.toml", 0.0),
    "s_graph-a0.3": ("configs/ablation_s_graph.toml", 0.3),
    "t_graph-a0.3": ("configs/ablation_t_graph.toml", 0.3),
}
# The trainer of every committed table run (before packed rows, 2026-12-22): the study's
# specs keep it, so that a run trained to fill a table is its neighbours' kind
# (docs/decisions.md, "Packed rows"); a new table from scratch may drop it.
TABLES_TRAIN = tuple(LEGACY_TRAIN.items())
TABLES = {1: ("base", "st_graph-a0.3"), 3: ("st_graph-a0.1", "st_graph-a0.5", "st_graph-a0"),
          4: ("s_graph-a0.3", "t_graph-a0.3")}
LABELS = {"base": "Base (ours)", "st_graph-a0.3": "KAGT a=0.3 (ours)",
          "st_graph-a0.1": "KAGT a=0.1 (ours)", "st_graph-a0.5": "KAGT a=0.5 (ours)",
          "st_graph-a0": "KAGT a=0, no MMD (ours)", "s_graph-a0.3": "S-Graph a=0.3 (ours)",
          "t_graph-a0.3": "T-Graph a=0.3 (ours)"}


def label(key: str) -> str:
    """The row label of a ``runs`` key (``aggregate.load``): a configuration in the default
    reading (``<config>@<reading>``, the runs ``*-<reading>_tables``) gets the plain label,
    the committed study's reading (the untagged runs) says so."""
    cfg, _, reading = key.partition("@")
    if reading or cfg == "base":
        return LABELS[cfg]
    return LABELS[cfg].replace(" (ours)", ", study reading (ours)")


# The committed study was trained with the "study" reading (readings.READINGS); its runs are
# named without a tag. Tables 1 and 4 again for the reading the screening chose (issue 18):
# these configurations, the Base runs kept, named with CHOSEN_TAG.
STUDY_READING = "study"
CHOSEN = DEFAULT_READING
CHOSEN_TAG = tables_tag(CHOSEN)
CHOSEN_CONFIGS = ("st_graph-a0.3", "s_graph-a0.3", "t_graph-a0.3")
# Issue 18's stress goal (and the screening's gate): at 2x and 3x walking speed, a run's
# best-of-20 ADE on its val split at most this factor of the same scene's and seed's Base.
STRESS_GOAL = {"2": 1.10, "3": 1.25}


def chosen_specs(seeds: Sequence[int] = (0, 1, 2), scenes: Sequence[str] = SCENES,
                 tables: Sequence[int] = (1, 4)) -> list:
    """The runs of Tables 1 and 4 (and, with 3 in ``tables``, Table 3's alphas) for the
    chosen reading: its KAGT configurations x ``scenes`` x ``seeds``, never the Base (the
    study's runs are kept), in the study's order (KAGT with every seed first, then the
    other tables' seed 0, then their other seeds)."""
    configs = [c for t in sorted(set(tables) | {1}) for c in TABLES.get(t, ())
               if c != "base" and (t in tables or c in CHOSEN_CONFIGS)]
    if 3 not in tables:
        configs = [c for c in configs if c in CHOSEN_CONFIGS]
    return study_specs(tuple(sorted(set(tables) | {1})), seeds, scenes, configs,
                       reading=CHOSEN, tag=CHOSEN_TAG)


def study_specs(tables: Sequence[int] = (1, 3, 4), seeds: Sequence[int] = (0, 1, 2),
                scenes: Sequence[str] = SCENES, configs: Sequence[str] | None = None,
                reading: str = STUDY_READING, tag: str | None = None) -> list:
    """The study's runs (``study.RunSpec``), most important first: Table 1 with every seed,
    then the other tables with the first seed, then the other tables' remaining seeds.
    ``configs``: only these ``STUDY`` configurations of the chosen tables (None: all);
    ``reading``: the KAGT reading they are trained with, ``tag`` their name suffix."""
    bad = [t for t in tables if t not in TABLES]
    if bad:
        raise ValueError(f"unknown table(s) {bad}; the study has tables {sorted(TABLES)}")
    in_tables = [c for t in tables for c in TABLES[t]]
    if configs is not None:
        bad = [c for c in configs if c not in in_tables]
        if bad:
            raise ValueError(f"configuration(s) {bad} are not in table(s) {list(tables)}, "
                             f"which have {in_tables}")
    keep = set(in_tables if configs is None else configs)
    seeds = list(seeds)
    first = [c for c in TABLES.get(1, ()) if 1 in tables and c in keep]
    rest = [c for t in tables if t != 1 for c in TABLES[t] if c in keep]
    order = [(c, s) for s in seeds for c in first]
    order += [(c, s) for s in seeds[:1] for c in rest]
    order += [(c, s) for s in seeds[1:] for c in rest]
    out, seen = [], set()
    for c, s in order:
        path, alpha = STUDY[c]
        for sc in scenes:
            model, train = reading_fields(reading)
            spec = RunSpec(path, sc, s, tag, alpha, model=model, train=train + TABLES_TRAIN)
            if spec.name not in seen:
                seen.add(spec.name)
                out.append(spec)
    return out


def config_of(name: str, tag: str | None = None) -> str | None:
    """The study configuration of a results folder name ``<scene>-<variant>-a<alpha>-s<seed>``
    with the name suffix ``tag`` (None: the committed study's untagged runs; a folder with
    another tag, e.g. a diagnostic run, gives None)."""
    rn = RunName.parse(name)
    if rn is None or rn.tag != tag:
        return None
    key = "base" if rn.variant == "base" else f"{rn.variant}-a{rn.alpha:g}"
    return key if key in STUDY else None
