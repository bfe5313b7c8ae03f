r"""The named simulation scenarios (docs/theory.md §7.3): a table of plain data.

Each name maps to how :func:`magfit.studies.simulate.simulate_scenario` builds it: the
software distortion of the paper (§7.1), the kind of calibration trajectory, the tilt
standard deviation of a planar calibration and a one-line description. The module
imports nothing, so the command line can offer the names (``magfit simulate --help``)
without loading the simulator.
"""

from __future__ import annotations

__all__ = ["PLANAR_TAUS_DEG", "SCENARIOS"]

#: Tilt standard deviations of the planar-calibration experiment, degrees (§7.3 step 8).
PLANAR_TAUS_DEG = (0.0, 0.5, 2.0, 5.0, 15.0)


def _scenario_table() -> dict[str, tuple[str, str, float | None, str]]:
    table = {
        "paper-b": ("b", "hand", None, "hand-held calibration, 'b only' (Tests 1-1, 2-1)"),
        "paper-cb": ("Cb", "hand", None, "hand-held calibration, 'C and b' (Tests 1-2, 2-2)"),
        "paper-b-uniform": ("b", "uniform", None, "i.i.d. uniform attitudes, 'b only'"),
        "paper-cb-uniform": ("Cb", "uniform", None, "i.i.d. uniform attitudes, 'C and b'"),
        "paper-csym": ("Csym", "hand", None, "hand-held, symmetric C (no rotation) and b"),
        "native": ("none", "hand", None, "hand-held, sensor-native errors only"),
    }
    for tau in PLANAR_TAUS_DEG:
        table[f"planar-{tau:g}"] = ("b", "planar", tau, f"planar calibration, tilt s.d. {tau:g}°")
    return table


#: Scenario name → (distortion, calibration trajectory, τ in degrees, description).
SCENARIOS = _scenario_table()
