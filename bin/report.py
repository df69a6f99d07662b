#!/usr/bin/env python
"""``python bin/report.py ...``: the command ``kagt-report`` (``kagt_jax.commands.report``)."""

import sys

from kagt_jax.commands.report import cli

if __name__ == "__main__":
    sys.exit(cli())
