"""The named pretrained models serve the reading the reproduction chose
(``kagt_repro.readings``): the plain names point to its committed runs."""

from pathlib import Path

from kagt_jax.evaluation.sources import PRETRAINED

REPO = Path(__file__).resolve().parents[2]
RUNS = REPO / "results" / "runs"


def test_a_plain_name_points_to_the_chosen_reading_only_when_all_its_runs_exist():
    from kagt_jax.config import SCENES
    from kagt_jax.evaluation.sources import parse_pretrained
    from kagt_jax.pretrained import READING
    from kagt_repro.readings import DEFAULT_READING, tables_tag

    assert READING == DEFAULT_READING  # the served names are the reproduction's choice

    chosen = tables_tag(DEFAULT_READING)
    for name in ("kagt", "s_graph", "t_graph"):
        e = PRETRAINED[name]
        # the explicit names always exist and mean what they say (the old "<name>_rb" is
        # the plain name now)
        assert PRETRAINED[f"{name}_study"].tag is None
        assert parse_pretrained(f"{name}_{DEFAULT_READING}") == (name, None)
        assert PRETRAINED[f"{name}_study"].variant == e.variant
        if e.tag == chosen:  # moved: every scene and seed of the chosen reading is committed
            for scene in SCENES:
                got = sorted(RUNS.glob(f"{scene}-{e.variant}-a0.3-s[012]-{chosen}"))
                assert len(got) == 3 and all((g / "result.json").is_file() for g in got), \
                    (name, scene)
        else:
            assert e.tag is None
    # all 45 runs of Tables 1 and 4 in the chosen reading are committed (issue 18)
    assert all(PRETRAINED[n].tag == chosen for n in ("kagt", "s_graph", "t_graph"))

