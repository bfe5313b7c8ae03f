"""Regenerate docs/real-data.md from template.md by running every command it quotes.

Run from the repository root with the recordings at ../shared/data:
``python docs/real-data/generate.py``. Every table in the page is the unedited output of
the command printed above it.
"""

from __future__ import annotations

import datetime
import pathlib
import re
import shlex
import subprocess
import sys

HERE = pathlib.Path(__file__).resolve().parent
D = "../shared/data"
TYREX = f"{D}/tyrex"
B32 = f"{D}/broad/32_disturbed_attached_magnet_1cm.csv.gz"
B34 = f"{D}/broad/34_disturbed_attached_magnet_3cm.csv.gz"
SUN = f"{D}/sunsided"
WINDOWS = "--fit-range 45:70 --test-range 72:95 --unit uT"
SUN_OPTS = "--gravity-sign --unit G"
CMDS = {
    "TYREX": (
        f"magfit compare {TYREX}/calib_mag_Nexus5_d1.csv.gz "
        f"{TYREX}/Thibaud_Nexus5_NoDist_Texting.csv.gz {TYREX}/Thibaud_Nexus5_NoDist_AR.csv.gz "
        f"{TYREX}/Thibaud_Nexus5_Dist_Texting.csv.gz --forward y "
        "--baseline-offset-columns android_bias_mx,android_bias_my,android_bias_mz --unit uT"
    ),
    "BROAD32": f"magfit compare {B32} {B32} {WINDOWS}",
    "BROAD34": f"magfit compare {B34} {B34} {WINDOWS}",
    "SUNROT": (
        f"magfit compare {SUN}/full-sphere.csv.gz {SUN}/rotate-ccw-around-z-pointing-up.csv.gz "
        f"{SUN}/rotate-ccw-around-x-pointing-forward.csv.gz "
        f"{SUN}/unmoved-with-x-pointing-forward.csv.gz {SUN_OPTS}"
    ),
    "SUNTILT45": (
        f"magfit compare {SUN}/full-sphere.csv.gz {SUN}/roll-and-tilt-at-45-90.csv.gz "
        f"--test-range 7:18 {SUN_OPTS}"
    ),
    "SUNTILT90": (
        f"magfit compare {SUN}/full-sphere.csv.gz {SUN}/roll-and-tilt-at-45-90.csv.gz "
        f"--test-range 22:34 {SUN_OPTS}"
    ),
    "SUNLEVEL": (
        f"magfit compare {SUN}/full-sphere.csv.gz {SUN}/roll-and-tilt-at-45-90.csv.gz "
        f"--test-range 0:2 {SUN_OPTS}"
    ),
}


def fmt_cmd(cmd: str) -> str:
    """The command as a shell line wrapped at 92 columns."""
    lines, cur = [], "$"
    for part in shlex.split(cmd):
        if len(cur) + 1 + len(part) > 92:
            lines.append(cur + " \\")
            cur = "   "
        cur += " " + part
    lines.append(cur)
    return "\n".join(lines)


def main() -> None:
    out = {}
    for key, cmd in CMDS.items():
        res = subprocess.run(shlex.split(cmd), capture_output=True, text=True)
        if res.returncode not in (0, 1):
            sys.exit(f"{key}: exit {res.returncode}: {res.stderr}")
        out[key] = "```\n" + fmt_cmd(cmd) + "\n\n" + res.stdout.rstrip() + "\n```"
    check = HERE / "gyro_check.py"
    gyro = subprocess.run([sys.executable, str(check)], capture_output=True, text=True, check=True)
    out["GYRO"] = "```\n" + gyro.stdout.rstrip() + "\n```"
    out["GYROSRC"] = "```python\n" + check.read_text().rstrip() + "\n```"
    rev = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    now = datetime.datetime.now(datetime.timezone.utc)
    out["STAMP"] = f"{now:%Y-%m-%d %H:%M} UTC, checkout at commit {rev}"
    text = re.sub(r"\{\{(\w+)\}\}", lambda m: out[m.group(1)], (HERE / "template.md").read_text())
    (HERE.parent / "real-data.md").write_text(text)
    print("wrote docs/real-data.md")


if __name__ == "__main__":
    main()
