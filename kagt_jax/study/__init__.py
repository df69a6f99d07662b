"""Layer 5, study: the paper's numbers, committed results, the report, parity, screening.

Modules: ``paper`` (the paper's tables, the study's configurations), ``results`` (committed
``results/runs/`` folders, provenance), ``report`` (docs/RESULTS.md and its figures),
``parity`` (against the reference's runs), ``screening`` (the KAGT readings). Imports every
layer below.
"""
