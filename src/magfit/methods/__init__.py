"""Built-in calibration methods; importing this package registers them.

One module per method family. Each opens with its model, parameters, minimum data and
the equations of ``ALGORITHMS.md`` it implements.
"""

from . import quadric, sphere  # noqa: F401
