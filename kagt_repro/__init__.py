"""The paper reproduction, apart from the library: the paper's numbers, committed results,
the report, parity, screening, the forecaster study (issue 32) and the fault probe.

It imports ``kagt_jax`` (any layer) and ``kagt_jax`` never imports it
(``tests/lib/test_layout.py``); its commands are ``kagt_repro.commands`` (``bin/study.py``,
``bin/screen.py``, ``bin/report.py``, ``bin/forecast.py``, ``scripts/fault_probe.py``).
Most of it reads and writes the checkout's ``results/`` and ``docs/``.

Modules: ``paper`` (the paper's tables, the study's configurations), ``results`` (committed
``results/runs/`` folders, provenance), ``aggregate`` (the committed runs read and
aggregated per seed), ``report`` (docs/RESULTS.md: tables and claims) with ``cells``
(its markdown cells), ``claims`` (the claims' paired bootstrap), ``chosen`` (the chosen
reading's tables) and ``field`` (field metrics, categories), ``figures`` (its PNGs),
``parity`` (against the reference's runs), ``screening`` (the KAGT readings),
``forecaster``, ``final`` and ``pairing`` (issue 32).
"""
