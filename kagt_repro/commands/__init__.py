"""The reproduction's commands (``kagt-study``, ``kagt-screen``, ``kagt-report``,
``kagt-forecast``, ``kagt-fault-probe``; ``bin/*.py`` and ``scripts/fault_probe.py`` run the
same). Each parses its flags and calls ``kagt_repro`` and the library.
"""
