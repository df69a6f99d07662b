"""The command-line tools (``kagt-train``, ``kagt-eval``, ...; ``bin/*.py`` wrap the same).

Each module parses its flags and calls the library: the layers below do the work. Top layer:
it may import any other.
"""
