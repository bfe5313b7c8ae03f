"""Outputs: exports into firmware formats, plots and the HTML report."""
