#!/usr/bin/env python
"""``python bin/train.py ...``: the command ``kagt-train`` (``kagt_jax.commands.train``)."""

import sys

from kagt_jax.commands.train import cli

if __name__ == "__main__":
    sys.exit(cli())
