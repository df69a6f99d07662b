#!/usr/bin/env python
"""``python scripts/fault_probe.py ...``: the command ``kagt-fault-probe``
(``kagt_repro.commands.fault_probe``): bad input and interrupted runs, end to end."""

import sys

from kagt_repro.commands.fault_probe import cli

if __name__ == "__main__":
    sys.exit(cli())
