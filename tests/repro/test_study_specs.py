"""The study's run specs (``kagt_repro.paper``) and ``bin/study.py --list``: order, filters,
the chosen reading's tables."""

import pytest


def test_study_order_and_config_filter():
    from kagt_repro.paper import study_specs

    names = [s.name for s in study_specs((1, 3, 4), (0, 1), ("eth", "hotel"))]
    assert len(names) == len(set(names)) == 7 * 2 * 2
    # Table 1 with every seed first, then the other tables with seed 0, then seed 1
    assert names[:8] == ["eth-base-a0-s0", "hotel-base-a0-s0", "eth-st_graph-a0.3-s0",
                         "hotel-st_graph-a0.3-s0", "eth-base-a0-s1", "hotel-base-a0-s1",
                         "eth-st_graph-a0.3-s1", "hotel-st_graph-a0.3-s1"]
    assert names.index("eth-t_graph-a0.3-s0") < names.index("eth-st_graph-a0.1-s1")
    part = [s.name for s in study_specs((3,), (1, 2), ("eth",), ["st_graph-a0"])]
    assert part == ["eth-st_graph-a0-s1", "eth-st_graph-a0-s2"]
    with pytest.raises(ValueError, match="not in table"):
        study_specs((3,), (0,), ("eth",), ["base"])


def test_chosen_reading_tables_keep_the_base_and_add_table_3_on_request(capsys):
    from kagt_repro.commands.study import main
    from kagt_repro.paper import chosen_specs

    t14 = [s.name for s in chosen_specs((0, 1), ("eth",))]
    assert t14 == ["eth-st_graph-a0.3-s0-rb_tables", "eth-st_graph-a0.3-s1-rb_tables",
                   "eth-s_graph-a0.3-s0-rb_tables", "eth-t_graph-a0.3-s0-rb_tables",
                   "eth-s_graph-a0.3-s1-rb_tables", "eth-t_graph-a0.3-s1-rb_tables"]
    t3 = [s.name for s in chosen_specs((0,), ("eth",), tables=(3,))]
    assert t3 == ["eth-st_graph-a0.3-s0-rb_tables", "eth-st_graph-a0.1-s0-rb_tables",
                  "eth-st_graph-a0.5-s0-rb_tables", "eth-st_graph-a0-s0-rb_tables"]
    assert all(s.cfg().model.spatial_norm == "residual" for s in
               chosen_specs((0,), ("eth",), tables=(1, 3, 4)))  # the chosen reading, all
    assert main(["--chosen", "--tables", "3", "--list"]) == 0
    assert len(capsys.readouterr().out.splitlines()) == 4 * 5 * 3


def test_study_cli_lists_a_filtered_part(capsys):
    from kagt_repro.commands import study as cli

    assert cli.main(["--tables", "3", "--configs", "st_graph-a0", "--scenes", "eth",
                     "--seeds", "1,2", "--list"]) == 0
    assert capsys.readouterr().out.split() == ["1", "eth-st_graph-a0-s1", "2",
                                               "eth-st_graph-a0-s2"]
    assert cli.main(["--tables", "1", "--configs", "st_graph-a0", "--list"]) == 2

