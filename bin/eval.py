#!/usr/bin/env python
"""``python bin/eval.py ...``: the command ``kagt-eval`` (``kagt_jax.commands.eval``)."""

import sys

from kagt_jax.commands.eval import cli

if __name__ == "__main__":
    sys.exit(cli())
