#!/usr/bin/env python
"""``python bin/study.py ...``: the command ``kagt-study`` (``kagt_repro.commands.study``)."""

import sys

from kagt_repro.commands.study import cli

if __name__ == "__main__":
    sys.exit(cli())
