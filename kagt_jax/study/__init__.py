"""Layer 5, study: the paper's numbers, committed results, the report, parity, screening.

Modules: ``paper`` (the paper's tables, the study's configurations), ``results`` (committed
``results/runs/`` folders, provenance), ``aggregate`` (the committed runs read and
aggregated per seed), ``report`` (docs/RESULTS.md: tables and claims) with ``cells``
(its markdown cells), ``claims`` (the claims' paired bootstrap), ``chosen`` (the chosen
reading's tables) and ``field`` (field metrics, categories), ``figures`` (its PNGs),
``parity`` (against the reference's runs), ``screening`` (the KAGT readings). Imports every
layer below.
"""
