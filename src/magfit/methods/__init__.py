"""Calibration methods: the registry, the ``fit`` entry point and one module per family."""
