"""The x-io Fusion export, compiled and run against Fusion's two magnetometer models.

Fusion v1.2 and later: ``FusionModelMagnetic(u, S, h) = S (u − h)`` (Fusion/FusionModel.h,
and FusionCalibrationMagnetic in FusionCalibration.h). Before v1.2 the model was
``S u − h``. The C harness below declares Fusion's ``FusionVector``/``FusionMatrix``
unions (both layouts of the matrix union: ``float array[9]`` now, ``float array[3][3]``
in older releases) and each model function, written here from those definitions.
"""

from __future__ import annotations

import re
import shutil
import subprocess

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import magfit
from helpers import ellipsoid_data
from magfit.core.calibration import Calibration
from magfit.core.errors import InputError
from magfit.outputs.export import export_calibration

RAW = ellipsoid_data(120, noise=0.0, seed=9)

HARNESS = r"""
#include <stdio.h>
typedef union {{ float array[3]; struct {{ float x; float y; float z; }} axis; }} FusionVector;
typedef union {{
    float array{layout};
    struct {{ float xx; float xy; float xz; float yx; float yy; float yz;
             float zx; float zy; float zz; }} element;
}} FusionMatrix;
static FusionVector mul(const FusionMatrix m, const FusionVector v) {{
    FusionVector r;
    r.axis.x = m.element.xx * v.axis.x + m.element.xy * v.axis.y + m.element.xz * v.axis.z;
    r.axis.y = m.element.yx * v.axis.x + m.element.yy * v.axis.y + m.element.yz * v.axis.z;
    r.axis.z = m.element.zx * v.axis.x + m.element.zy * v.axis.y + m.element.zz * v.axis.z;
    return r;
}}
static FusionVector sub(const FusionVector a, const FusionVector b) {{
    FusionVector r;
    r.axis.x = a.axis.x - b.axis.x;
    r.axis.y = a.axis.y - b.axis.y;
    r.axis.z = a.axis.z - b.axis.z;
    return r;
}}
/* v1.2+: S (u - h); v1.0/1.1: S u - h */
static FusionVector model(const FusionVector u, const FusionMatrix s, const FusionVector h) {{
    return {model};
}}
#include "cal.h"
int main(void) {{
    double x, y, z;
    while (scanf("%lf %lf %lf", &x, &y, &z) == 3) {{
        FusionVector u;
        u.axis.x = (float)x;
        u.axis.y = (float)y;
        u.axis.z = (float)z;
        const FusionVector m = model(u, softIronMatrix, hardIronOffset);
        printf("%.9g %.9g %.9g\n", (double)m.axis.x, (double)m.axis.y, (double)m.axis.z);
    }}
    return 0;
}}
"""
MODELS = {"1.2": "mul(s, sub(u, h))", "1.0": "sub(mul(s, u), h)"}


def _cal() -> Calibration:
    base = magfit.fit(RAW, "quadric", unit="mG")
    rot = Rotation.from_rotvec([0.3, -0.2, 0.4]).as_matrix()  # non-symmetric: order matters
    return base.replace(soft_iron_matrix=rot @ base.soft_iron_matrix, frame="aligned")


def _parse(text: str) -> tuple[np.ndarray, np.ndarray]:
    m = re.search(r"softIronMatrix = \{\.element = \{(.*?)\}\};", text).group(1)
    v = re.search(r"hardIronOffset = \{\.axis = \{(.*?)\}\};", text).group(1)
    el = dict(re.findall(r"\.(\w+) = (\S+?)f\b", m))
    ax = dict(re.findall(r"\.(\w+) = (\S+?)f\b", v))
    s = np.array([[float(el[a + b]) for b in "xyz"] for a in "xyz"])
    return s, np.array([float(ax[a]) for a in "xyz"])


@pytest.mark.parametrize("version", ["1.2", "1.0"])
def test_each_version_reproduces_apply_in_its_own_model(version):
    cal = _cal()
    text = export_calibration(cal, "fusion", fusion_version=version)
    s, h = _parse(text)
    out = (RAW - h) @ s.T if version == "1.2" else RAW @ s.T - h
    np.testing.assert_allclose(out, cal.apply(RAW), rtol=1e-9, atol=1e-12)
    # the wrong model is far off (the 178 deg errors of the issue): the header must say
    wrong = RAW @ s.T - h if version == "1.2" else (RAW - h) @ s.T
    assert np.max(np.linalg.norm(wrong - cal.apply(RAW), axis=1)) > 0.1
    assert ("v1.2 and later" in text) == (version == "1.2")
    assert ("Fusion v1.0/v1.1: FusionCalibrationMagnetic" in text) == (version == "1.0")


def test_literals_have_f_and_full_braces():
    text = export_calibration(_cal(), "fusion")
    code = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    numbers = re.findall(r"=\s*([-+0-9.e]+\w?)", code)
    assert len(numbers) == 12 and all(n.endswith("f") for n in numbers)
    assert "{.element = {" in code and "{.axis = {" in code


@pytest.mark.parametrize("layout", ["[9]", "[3][3]"])
@pytest.mark.parametrize("version", ["1.2", "1.0"])
def test_header_compiles_without_warnings_and_matches(tmp_path, version, layout):
    cc = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        pytest.skip("no C compiler")
    cal = _cal()
    (tmp_path / "cal.h").write_text(export_calibration(cal, "fusion", fusion_version=version))
    (tmp_path / "main.c").write_text(HARNESS.format(layout=layout, model=MODELS[version]))
    exe = tmp_path / "fusion_check"
    flags = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-Wfloat-conversion", "-pedantic"]
    flags += ["-Wconversion", "-Wdouble-promotion", "-Wmissing-braces"]
    res = subprocess.run(
        [cc, *flags, "-o", str(exe), str(tmp_path / "main.c")], capture_output=True, text=True
    )
    assert res.returncode == 0, res.stderr
    stdin = "\n".join(" ".join(repr(float(v)) for v in row) for row in RAW) + "\n"
    run = subprocess.run([str(exe)], input=stdin, capture_output=True, text=True, check=True)
    got = np.array([[float(v) for v in line.split()] for line in run.stdout.splitlines()])
    expected = cal.apply(RAW)
    err = np.linalg.norm(got - expected, axis=1) / np.linalg.norm(expected, axis=1)
    assert err.max() < 1e-5  # float arithmetic


def test_fusion_version_is_checked():
    with pytest.raises(InputError, match="fusion_version"):
        export_calibration(_cal(), "fusion", fusion_version="2")
