#!/usr/bin/env python
"""``python bin/finetune.py ...``: ``kagt_repro.commands.finetune``."""

import sys

from kagt_repro.commands.finetune import cli

if __name__ == "__main__":
    sys.exit(cli())
