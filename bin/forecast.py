#!/usr/bin/env python
"""``python bin/forecast.py ...``: ``kagt-forecast`` (``kagt_repro.commands.forecast``)."""

import sys

from kagt_repro.commands.forecast import cli

if __name__ == "__main__":
    sys.exit(cli())
