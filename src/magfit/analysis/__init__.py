"""Analysis of a calibration: heading-error evaluation, diagnostics, parameter uncertainty."""
