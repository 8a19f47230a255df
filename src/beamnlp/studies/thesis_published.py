"""The thesis's published numbers (seed text, OCR): gain tables, eigenvalue tables, PIs.

Used by the thesis study (``beamnlp.studies.thesis``) and the robust study (Table 8.1).
"""
from __future__ import annotations

FULL_NAMES = ("G_sys", "G_th", "G_ST1", "G_ST2", "G_ST3", "G_thdot", "G_ST2dot", "G_ST3dot",
              "G_est_th", "G_est_ST2", "G_est_ST3")
PARTIAL_NAMES = ("G_sys", "G_th", "G_ST1", "G_ST2", "G_ST3", "G_thdot", "G_est_th")

#: the thesis's published numbers (seed OCR; the rate-gain rows are G_thdot, G_ST2dot, G_ST3dot)
THESIS = {
    "example": {
        "table_gains": "7.1", "table_eigs": "7.2",
        "min_norm": dict(zip(FULL_NAMES, (28.31, 1.749, -1.634, -7.726, 7.387, -2.092, 14.82, 24.34,
                                          4.366, 6.417, 4.380))),
        "min_sens": dict(zip(FULL_NAMES, (30.23, 1.805, 3.423, -15.30, 13.67, -0.8265, 18.63, 17.93,
                                          4.977, 5.309, 4.885))),
        "eig_min_norm": "-2.50 +- 55.4j, -2.50 +- 14.3j, -2.50 +- 3.34j, -2.50, -3723, -40.1, -45.1, -49.7",
        "eig_min_sens": "-2.50 +- 55.1j, -2.51 +- 15.5j, -2.50 +- 3.37j, -2.49, -3722, -38.5, -46.3, -50.1",
        "pi_min_norm": 280.0, "pi_min_sens": 110.0, "gain_norm_change_percent": 13.0,
        "gsys_plus1_re_change_percent": "0.8, 2.8 (OCR), 2.8, 5.6, 0.0, -0.25, 0.0, 0.4 -> "
                                        "0.8, 0.0, 2.4, 5.2, 0.0, -0.78, 0.0, 0.0",
    },
    "experimental": {
        "table_gains": "7.6", "table_eigs": "7.7",
        "min_norm": dict(zip(FULL_NAMES, (4.075, 0.1048, 4.834, 2.636, 0.8302, 0.4095, 1.145, 0.7031,
                                          4.659, 4.602, 4.075))),
        "min_sens": dict(zip(FULL_NAMES, (5.064, 0.1036, 5.846, 1.379, -1.735, 0.3819, 1.598, 1.136,
                                          4.517, 4.521, 5.325))),
        "eig_min_norm": "-4.16 +- 65.3j, -6.10 +- 28.5j, -2.50 +- 5.14j, -2.50 +- 0.94j, -37.3, -45.2, -49.8",
        "eig_min_sens": "-4.16 +- 63.3j, -6.28 +- 18.8j, -2.50 +- 9.03j, -2.49 +- 1.12j, -37.5, -45.5, -49.6",
        "pi_min_norm": 4210.0, "pi_min_sens": 1800.0, "gain_norm_change_percent": 9.0,
        "gsys_plus1_re_change_percent": "0.2, -0.33, -5.2, 6.4, -0.26, 0.0, 0.0 -> "
                                        "0.0, -0.8, -0.8, 3.2, -0.27, 0.0, 0.0",
    },
    "eig_tables": {
        "example": {"min_norm": [-2.5 + 55.4j, -2.5 + 14.3j, -2.5 + 3.34j, -2.5, -3723, -40.1, -45.1, -49.7],
                    "min_sens": [-2.5 + 55.1j, -2.51 + 15.5j, -2.5 + 3.37j, -2.49, -3722, -38.5, -46.3, -50.1]},
        "experimental": {"min_norm": [-4.16 + 65.3j, -6.10 + 28.5j, -2.5 + 5.14j, -2.5 + 0.94j, -37.3, -45.23, -49.8],
                         "min_sens": [-4.16 + 63.3j, -6.28 + 18.8j, -2.5 + 9.03j, -2.49 + 1.12j, -37.45, -45.47, -49.58]},
    },
    "table_8_1": dict(zip(FULL_NAMES, (2.496, 0.7308, 2.556, 3.529, 1.740, 5.684, 12.46, 3.809,
                                       2.232, 2.123, 2.508))),
    "table_8_2": dict(zip(PARTIAL_NAMES, (0.651, 0.4813, 7.979, 30.12, 21.20, 1.798, 3.389))),
}

#: the PI reduction the thesis's text states for both systems (seed Ch. 7: "a significant 72 %")
TEXT_PI_REDUCTION_PERCENT = {"example": 72.0, "experimental": 72.0}
