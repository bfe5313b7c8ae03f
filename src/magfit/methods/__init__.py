"""Built-in calibration methods; importing this package registers them.

One module per method family. Each opens with its model, parameters, minimum data and
the equations of ``ALGORITHMS.md`` it implements.
"""

from . import (  # noqa: F401
    aligned,
    auto,
    de,
    ekf,
    ligriffiths,
    magical,
    minmax,
    ml,
    nls,
    nxp,
    quadric,
    rls,
    robust,
    sphere,
    twostep,
)
