r"""Generate the shared C/Python test vectors of the C core (``c/``, ``docs/c-core.md``).

Each case is simulated data (never a recording) of a few hundred samples plus the results
of the float64 Python reference on it:

* ``sphere``, ``quadric``, ``nxp10``, ``li-griffiths`` (``k_search=False``: the C core
  uses the fixed k = 4 of docs/theory.md §4.3) through :func:`magfit.fit`;
* for the forgetting-factor case, weighted least squares with weights
  ``λ^(N−1−k)`` (:func:`weighted_reference`, checked against :func:`magfit.fit` with unit
  weights by ``tests/c/test_c_core.py``);
* for the gating case, :func:`gate_reference`, a Python port of ``c/magfit/magfit_gate.c``;
* headings from scipy's ZYX yaw of the simulated attitude (eq. H3, docs/theory.md §5.2),
  which eq. H1 must reproduce for a true field.

Writes ``tests/vectors/<case>.json`` and the C header ``c/tests/vectors.h``. Run::

    python tests/vectors/generate.py

``tests/c/test_c_core.py`` regenerates everything in memory and fails when the files on disk
differ.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

import magfit
from magfit.core.files import atomic_write_text
from magfit.core.linear import quadric_to_ellipsoid

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
HEADER = REPO / "c" / "tests" / "vectors.h"

#: C enum values of ``magfit_method`` and ``magfit_status`` (``c/magfit/magfit_types.h``).
METHOD_ID = {"sphere": 0, "quadric": 1, "nxp10": 2, "li-griffiths": 3}
STATUS_ID = {"ok": 0, "singular": 4, "not_ellipsoid": 5}
METHOD_OPTIONS = {"li-griffiths": {"k_search": False}}

T_GEN = np.array([[1.30, 0.15, -0.10], [0.05, 0.80, 0.20], [-0.10, 0.25, 1.20]])
O_GEN = np.array([450.0, -350.0, 250.0])
F_MG = 507.7

GATE_CELLS = 4


def _unit(n: int, rng: np.random.Generator) -> np.ndarray:
    u = rng.normal(size=(n, 3))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def _sig(x: float) -> float:
    """Round to 12 significant digits (stable text across LAPACK builds)."""
    return float(f"{x:.12g}")


def precondition_weighted(mag: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, float]:
    """Weighted mean and weighted RMS radius (the C solver's pre-conditioning)."""
    mu = (w[:, None] * mag).sum(axis=0) / w.sum()
    d = mag - mu
    return mu, float(np.sqrt((w * np.einsum("ij,ij->i", d, d)).sum() / w.sum()))


def weighted_reference(mag: np.ndarray, method: str, w: np.ndarray) -> dict:
    r"""Weighted ``sphere`` / ``quadric`` fit (eqs. S1, A2–A4) by row-scaled least squares.

    Parameters
    ----------
    mag : ndarray, shape (N, 3)
    method : {"sphere", "quadric"}
    w : ndarray, shape (N,)
        Positive sample weights.

    Returns
    -------
    dict
        ``status`` and, when ``"ok"``, ``offset`` (3), ``matrix`` (3×3, unit sphere),
        ``radius`` (raw units).
    """
    mu, s = precondition_weighted(mag, w)
    u = (mag - mu) / s
    sw = np.sqrt(w)[:, None]
    if method == "sphere":
        x = np.c_[u, np.ones(len(u))] * sw
        beta = np.linalg.lstsq(x, np.einsum("ij,ij->i", u, u) * sw[:, 0], rcond=None)[0]
        centre = 0.5 * beta[:3]
        r2 = beta[3] + centre @ centre
        if not r2 > 0:
            return {"status": "not_ellipsoid"}
        radius = math.sqrt(r2)
        return {
            "status": "ok",
            "offset": mu + s * centre,
            "matrix": np.eye(3) / (radius * s),
            "radius": radius * s,
        }
    x, y, z = u.T
    phi = np.c_[x * x, y * y, z * z, x * y, x * z, y * z, x, y, z] * sw
    a, b, c, d, e, f, g, h, k = np.linalg.lstsq(phi, -sw[:, 0], rcond=None)[0]
    a_q = np.array([[a, d / 2, e / 2], [d / 2, b, f / 2], [e / 2, f / 2, c]])
    offset, matrix, ratios, message = quadric_to_ellipsoid(a_q, np.array([g, h, k]), 1.0)
    if message:
        return {"status": "not_ellipsoid"}
    return {
        "status": "ok",
        "offset": mu + s * offset,
        "matrix": matrix / s,
        "radius": s / float(np.prod(ratios)) ** (1.0 / 6.0),
    }


def reference(mag: np.ndarray, method: str) -> dict:
    """Unweighted result of :func:`magfit.fit` in the vector format (unit sphere)."""
    cal = magfit.fit(mag, method, **METHOD_OPTIONS.get(method, {}))
    if not cal.success:
        msg = cal.message
        return {"status": "singular" if "degenerate" in msg else "not_ellipsoid"}
    w = np.asarray(cal.soft_iron_matrix)
    return {
        "status": "ok",
        "offset": np.asarray(cal.hard_iron_offset),
        "matrix": w,
        "radius": float(np.linalg.det(w)) ** (-1.0 / 3.0),
    }


def gate_bin(d: np.ndarray) -> int:
    """Cube-map bin of direction ``d`` (port of ``magfit_gate_bin``)."""
    ad = np.abs(d)
    if ad[0] >= ad[1] and ad[0] >= ad[2]:
        axis, (u, v) = 0, (d[1], d[2])
    elif ad[1] >= ad[2]:
        axis, (u, v) = 1, (d[0], d[2])
    else:
        axis, (u, v) = 2, (d[0], d[1])
    big = ad[axis]
    if not big > 0:
        return -1
    face = 2 * axis + (0 if d[axis] >= 0 else 1)

    def cell(r: float) -> int:
        return min(max(int((r + 1.0) * 0.5 * GATE_CELLS), 0), GATE_CELLS - 1)

    return (face * GATE_CELLS + cell(u / big)) * GATE_CELLS + cell(v / big)


def gate_reference(
    mag: np.ndarray,
    centre: np.ndarray | None,
    field_nominal: float,
    min_step: float,
    max_per_bin: int,
) -> np.ndarray:
    """Boolean accept mask of the direction-binned gate (docs/theory.md §4.7 rule 4)."""
    counts = np.zeros(6 * GATE_CELLS * GATE_CELLS, dtype=int)
    step_sq = (min_step * field_nominal) ** 2
    last = None
    accept = np.zeros(len(mag), dtype=bool)
    for k, y in enumerate(mag):
        if last is not None and float(np.sum((y - last) ** 2)) < step_sq:
            continue
        if centre is not None:
            b = gate_bin(y - centre)
            if b < 0 or counts[b] >= max_per_bin:
                continue
            counts[b] += 1
        last = y
        accept[k] = True
    return accept


def _ellipsoid(n, seed, t=T_GEN, offset=O_GEN, field=F_MG, noise=1.0):
    rng = np.random.default_rng(seed)
    h = _unit(n, rng) * field
    return h @ t.T + offset + rng.normal(scale=noise, size=(n, 3))


def _case(name, mag, *, field_nominal, methods, forgetting=1.0, gate=None, note="", status=None):
    mag = np.asarray(mag, dtype=float)
    w = forgetting ** np.arange(len(mag) - 1, -1, -1.0)
    used = mag
    case = {
        "name": name,
        "note": note,
        "field_nominal": field_nominal,
        "forgetting": forgetting,
        "mag": mag.tolist(),
    }
    if gate is not None:
        mask = gate_reference(
            mag, gate["centre"], field_nominal, gate["min_step"], gate["max_per_bin"]
        )
        case["gate"] = {
            "centre": list(map(float, gate["centre"])),
            "min_step": gate["min_step"],
            "max_per_bin": gate["max_per_bin"],
            "n_accepted": int(mask.sum()),
        }
        used = mag[mask]
    expected = []
    for method in methods:
        if status is not None:
            res = {"status": status}  # derived by hand (e.g. exactly planar → singular)
        elif forgetting < 1.0:
            res = weighted_reference(used, method, w)
        else:
            res = reference(used, method)
        entry = {"method": method, "status": res["status"]}
        if res["status"] == "ok":
            entry["offset"] = [_sig(v) for v in res["offset"]]
            entry["matrix"] = [_sig(v) for v in np.asarray(res["matrix"]).ravel()]
            entry["radius"] = _sig(res["radius"])
        expected.append(entry)
    case["expected"] = expected
    return case


def _heading_case() -> dict:
    rng = np.random.default_rng(7)
    rot = Rotation.random(200, random_state=rng)
    yaw, pitch, _ = rot.as_euler("ZYX").T
    keep = np.abs(pitch) < np.deg2rad(80.0)
    rot = rot[np.flatnonzero(keep)[:60]]
    yaw = yaw[np.flatnonzero(keep)[:60]]
    inc = np.deg2rad(53.7)
    m_n = 50.77 * np.array([math.cos(inc), 0.0, math.sin(inc)])
    return {
        "name": "heading",
        "note": "H1 on true fields at random attitudes (|pitch| < 80 deg) vs scipy ZYX yaw",
        "forward": [1.0, 0.0, 0.0],
        "acc": rot.inv().apply([0.0, 0.0, -9.81]).tolist(),
        "m": rot.inv().apply(m_n).tolist(),
        "heading": [_sig(v) for v in yaw],
    }


def build_cases() -> list[dict]:
    """All cases, deterministic (fixed seeds)."""
    all4 = ["sphere", "quadric", "nxp10", "li-griffiths"]
    rng = np.random.default_rng(1)
    sphere_mag = 48.0 * _unit(240, rng) + np.array([12.0, -30.0, 25.0])
    sphere_mag += rng.normal(scale=0.3, size=sphere_mag.shape)
    cases = [
        _case(
            "sphere_noisy",
            sphere_mag,
            field_nominal=50.0,
            methods=all4,
            note="isotropic 48 uT field, offset (12, -30, 25) uT, noise 0.3 uT",
        ),
        _case(
            "ellipsoid_general",
            _ellipsoid(300, 2),
            field_nominal=500.0,
            methods=all4,
            note="T_GEN distortion, O_GEN offset (mG), noise 1 mG",
        ),
        _case(
            "ellipsoid_forgetting",
            _ellipsoid(300, 3),
            field_nominal=500.0,
            forgetting=0.99,
            methods=["sphere", "quadric"],
            note="forgetting factor 0.99: weights 0.99^(N-1-k)",
        ),
    ]
    # Hyperboloid of one sheet x² + y² − z² = 1 (scaled): Method A must reject it.
    rng = np.random.default_rng(4)
    t = rng.uniform(-1.2, 1.2, 200)
    phi = rng.uniform(0, 2 * np.pi, 200)
    hyp = 40.0 * np.c_[np.cosh(t) * np.cos(phi), np.cosh(t) * np.sin(phi), np.sinh(t)]
    hyp += np.array([5.0, -3.0, 2.0]) + rng.normal(scale=0.05, size=hyp.shape)
    cases.append(
        _case(
            "hyperboloid",
            hyp,
            field_nominal=50.0,
            methods=["quadric", "nxp10", "li-griffiths"],
            note="samples on a hyperboloid of one sheet: quadric/nxp10 reject, LG fits",
        )
    )
    # Exactly planar samples (z constant): every 9/10-parameter normal matrix is singular.
    rng = np.random.default_rng(5)
    ang = rng.uniform(0, 2 * np.pi, 120)
    planar = np.c_[30.0 * np.cos(ang) + 3.0, 45.0 * np.sin(ang) - 7.0, np.full(120, 20.0)]
    cases.append(
        _case(
            "planar",
            planar,
            field_nominal=50.0,
            methods=["sphere", "quadric", "li-griffiths"],
            status="singular",
            note="exactly planar (z = 20): normal matrices singular (magfit.fit refuses it)",
        )
    )
    # Static holds (5 x 60 samples) then a tumble: the gate keeps one sample per hold.
    rng = np.random.default_rng(6)
    t_soft = np.array([[1.1, 0.05, 0.0], [0.05, 0.9, 0.02], [0.0, 0.02, 1.0]])
    off = np.array([20.0, -10.0, 35.0])
    holds = [np.tile(45.0 * _unit(1, rng) @ t_soft.T + off, (60, 1)) for _ in range(5)]
    holds = [h + rng.normal(scale=0.05, size=h.shape) for h in holds]
    tumble = 45.0 * _unit(200, rng) @ t_soft.T + off + rng.normal(scale=0.2, size=(200, 3))
    cases.append(
        _case(
            "gated_holds",
            np.vstack([*holds, tumble]),
            field_nominal=50.0,
            methods=["sphere", "quadric"],
            gate={"centre": [18.0, -9.0, 33.0], "min_step": 0.02, "max_per_bin": 3},
            note="5 static holds of 60 samples + 200 tumbling; gate min_step 1 uT, 3 per bin",
        )
    )
    return cases


def render_json(case: dict) -> str:
    """Stable JSON text of one case."""
    return json.dumps(case, indent=1) + "\n"


def _arr(values) -> str:
    vals = [repr(float(v)) for v in np.ravel(values)]
    lines = [", ".join(vals[i : i + 6]) for i in range(0, len(vals), 6)]
    return "{\n    " + ",\n    ".join(lines) + "}"


def render_header(cases: list[dict], heading: dict) -> str:
    """C header with every case (``c/tests/vectors.h``)."""
    out = [
        "/* Generated by tests/vectors/generate.py from the float64 Python reference.",
        " * Do not edit; regenerate with `python tests/vectors/generate.py`. */",
        "#ifndef MAGFIT_TEST_VECTORS_H",
        "#define MAGFIT_TEST_VECTORS_H",
        "",
        "typedef struct {",
        "    const char *method; /* registry key */",
        "    int method_id;      /* magfit_method */",
        "    int status;         /* expected magfit_status */",
        "    double offset[3];   /* raw units */",
        "    double matrix[9];   /* W for a unit sphere, row-major */",
        "    double radius;      /* raw units */",
        "} vec_expect;",
        "",
        "typedef struct {",
        "    const char *name;",
        "    int n;                 /* samples */",
        "    const double *mag;     /* n x 3, raw units */",
        "    double field_nominal;  /* raw units */",
        "    double forgetting;     /* lambda */",
        "    int gated;             /* 1: pass samples through magfit_gate first */",
        "    double gate_centre[3]; /* raw units */",
        "    double gate_min_step;  /* fraction of field_nominal */",
        "    int gate_max_per_bin;",
        "    int n_accepted;        /* expected accepted samples when gated */",
        "    int n_expect;",
        "    const vec_expect *expect;",
        "} vec_case;",
        "",
    ]
    for i, c in enumerate(cases):
        out.append(f"static const double vec_mag_{i}[] = {_arr(c['mag'])};")
        rows = []
        for e in c["expected"]:
            off = e.get("offset", [0.0] * 3)
            mat = e.get("matrix", [0.0] * 9)
            rows.append(
                f'    {{"{e["method"]}", {METHOD_ID[e["method"]]}, {STATUS_ID[e["status"]]}, '
                f"{{{', '.join(map(repr, off))}}},\n     {{{', '.join(map(repr, mat))}}}, "
                f"{e.get('radius', 0.0)!r}}}"
            )
        out.append(f"static const vec_expect vec_expect_{i}[] = {{\n" + ",\n".join(rows) + "};")
        out.append("")
    out.append(f"#define VEC_N_CASES {len(cases)}")
    out.append("static const vec_case vec_cases[VEC_N_CASES] = {")
    items = []
    for i, c in enumerate(cases):
        g = c.get("gate")
        centre = g["centre"] if g else [0.0, 0.0, 0.0]
        items.append(
            f'    {{"{c["name"]}", {len(c["mag"])}, vec_mag_{i}, {c["field_nominal"]!r}, '
            f"{c['forgetting']!r}, {1 if g else 0}, {{{', '.join(map(repr, centre))}}}, "
            f"{(g['min_step'] if g else 0.0)!r}, {g['max_per_bin'] if g else 0}, "
            f"{g['n_accepted'] if g else len(c['mag'])}, {len(c['expected'])}, vec_expect_{i}}}"
        )
    out.append(",\n".join(items) + "};")
    out += [
        "",
        f"#define VEC_N_HEADING {len(heading['heading'])}",
        f"static const double vec_heading_forward[3] = {_arr(heading['forward'])};",
        f"static const double vec_heading_accel[] = {_arr(heading['acc'])};",
        f"static const double vec_heading_m[] = {_arr(heading['m'])};",
        f"static const double vec_heading_expected[] = {_arr(heading['heading'])};",
        "",
        "#endif /* MAGFIT_TEST_VECTORS_H */",
        "",
    ]
    return "\n".join(out)


def render_all() -> dict[Path, str]:
    """Every generated file (path → text)."""
    cases = build_cases()
    heading = _heading_case()
    files = {HERE / f"{c['name']}.json": render_json(c) for c in cases}
    files[HERE / "heading.json"] = render_json(heading)
    files[HEADER] = render_header(cases, heading)
    return files


def main() -> int:
    for path, text in render_all().items():
        atomic_write_text(path, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
