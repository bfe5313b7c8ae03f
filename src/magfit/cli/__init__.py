"""The ``magfit`` command line (also ``python -m magfit``)."""
