#!/usr/bin/env python
"""``python bin/data.py ...``: the command ``kagt-data`` (``kagt_jax.commands.data``)."""

import sys

from kagt_jax.commands.data import cli

if __name__ == "__main__":
    sys.exit(cli())
