#!/usr/bin/env python
"""``python bin/predict.py ...``: the command ``kagt-predict`` (``kagt_jax.commands.predict``)."""

import sys

from kagt_jax.commands.predict import cli

if __name__ == "__main__":
    sys.exit(cli())
