#!/usr/bin/env python
"""``python bin/search.py ...``: ``kagt-search`` (``kagt_repro.commands.search``)."""

import sys

from kagt_repro.commands.search import cli

if __name__ == "__main__":
    sys.exit(cli())
