"""Write ``casts/S2_synthetic.EDF``: a Sippican XSV-02 export made for the tests, not a recording.

The header copies the layout of the real ``T5_00004.EDF`` (newer MK21
exports: ``FieldN`` lines ended by ``// Data``) with an XSV-02's probe type
and depth coefficients (z = 5.5895 t - 0.001476 t^2, from a real XSV-02
export's header). The sound velocity column is the real T-5 cast's own
column interpolated at the XSV's depths, plus seeded N(0, 0.05 m/s) noise,
rounded to 0.01 m/s as the MK21 writes it. Like a real XSV it writes 0.00
where the signal drops: one sample at t = 45.3 s, and every sample after
the wire breaks at t = 120.0 s. Run from this folder:
``../../.venv/bin/python make_xsv_edf.py``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

HERE = Path(__file__).parent / "casts"
HEADER = """\
// MK21 EXPORT DATA FILE  (EDF)
// File Information
Raw Data Filename:  C:\\DATA\\2023_Patch\\S2_00001.RDF
// System Information
Units            :  Metric
// Probe Information
Probe Type       :  XSV-02
Terminal Depth   :  2000 m
Depth Equation   :  Standard
Depth Coeff. 1   :  0.0
Depth Coeff. 2   :  5.5895
Depth Coeff. 3   :  -0.001476
Depth Coeff. 4   :  0.0
// Launch Information
Num Info Fields  :  6
Date of Launch   :  01/17/2023
Time of Launch   :  22:31:05
Sequence Number  :  1
Latitude         :  33 30.80000N
Longitude        :  118 47.90000W
Serial Number    :  00000000
// Memo
graphslam test file: synthetic, not a recording
// Hardware
MK21 Device      :  MK21/USB DAQ
// Post-Processing
Operations       :  None
// Data Fields
Num Data Fields   :  3
Field1            :  Time (sec)
Field2            :  Depth (m)
Field3            :  Sound Velocity (m/s)
// Data
"""


def main() -> None:
    t5 = np.loadtxt(HERE / "T5_00004.EDF", skiprows=37, encoding="latin-1")[:1030]
    time_s = np.round(np.arange(0, 1226) * 0.1, 1)  # 0.0 ... 122.5 s
    depth_m = np.round(5.5895 * time_s - 0.001476 * time_s**2, 2)
    rng = np.random.default_rng(20230117)
    speed = np.interp(depth_m, t5[:, 2], t5[:, 4]) + rng.normal(0.0, 0.05, time_s.size)
    speed = np.round(speed, 2)
    speed[(time_s == 45.3) | (time_s > 120.0)] = 0.0
    rows = [f"{t:.1f}\t{z:.2f}\t{c:.2f}" for t, z, c in zip(time_s, depth_m, speed, strict=True)]
    (HERE / "S2_synthetic.EDF").write_text(HEADER + "\n".join(rows) + "\n", encoding="latin-1")


if __name__ == "__main__":
    main()
