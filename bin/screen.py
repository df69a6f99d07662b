#!/usr/bin/env python
"""``python bin/screen.py ...``: the command ``kagt-screen`` (``kagt_repro.commands.screen``)."""

import sys

from kagt_repro.commands.screen import cli

if __name__ == "__main__":
    sys.exit(cli())
