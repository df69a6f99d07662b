#!/usr/bin/env python
"""``python bin/report.py ...``: the command ``kagt-report`` (``kagt_repro.commands.report``)."""

import sys

from kagt_repro.commands.report import cli

if __name__ == "__main__":
    sys.exit(cli())
