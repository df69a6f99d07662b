#!/usr/bin/env python
"""``python bin/sweep.py ...``: the command ``kagt-sweep`` (``kagt_jax.commands.sweep``)."""

import sys

from kagt_jax.commands.sweep import cli

if __name__ == "__main__":
    sys.exit(cli())
