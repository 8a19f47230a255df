"""Open-loop eigenvalues as the back-EMF damping K_T K_B / R_a goes from 0 to infinity (Fig. 5.2)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from .model import Plant


def root_locus(plant: Plant, values=None):
    """Eigenvalues of the open loop for each back-EMF value (lb in s).

    Returns (values, eigs) with eigs of shape (len(values), 2n), each row sorted by
    imaginary part then real part. The default sweep is logarithmic from 1e-3 to 1e6
    plus 0; the hub's own viscous term (C[0,0] minus the motor's back EMF) is kept.
    """
    if values is None:
        values = np.concatenate([[0.0], np.logspace(-3, 6, 400)])
    base_hub = plant.C[0, 0] - plant.motor.back_emf
    rows = []
    for v in values:
        C = plant.C.copy()
        C[0, 0] = base_hub + v
        p = replace(plant, C=C)
        rows.append(p.open_loop_eigenvalues())
    return np.asarray(values), np.array(rows)


def plot_root_locus(plant: Plant, path, values=None):
    """Draw ``root_locus(plant, values)`` into the figure file ``path`` (Fig. 5.2; whole and zoomed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    vals, eigs = root_locus(plant, values)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.8))
    for axis, lim in ((ax, None), (ax2, 8.0)):
        sc = None
        for j in range(eigs.shape[1]):
            sc = axis.scatter(eigs[:, j].real, eigs[:, j].imag, c=np.log10(vals + 1e-3), s=3, cmap="viridis")
        axis.plot(eigs[0].real, eigs[0].imag, "kx", ms=8, label="K_T K_B/R_a = 0")
        axis.plot(eigs[-1].real, eigs[-1].imag, "ro", mfc="none", ms=8, label=f"= {vals[-1]:.0e}")
        axis.axvline(0, color="0.6", lw=0.6)
        axis.set_xlabel("Re λ (1/s)")
        axis.set_ylabel("Im λ (rad/s)")
        if lim:
            axis.set_xlim(-lim, 0.5)
            axis.set_title("zoom near the imaginary axis")
        else:
            axis.set_xscale("symlog", linthresh=1.0)
            axis.set_title(f"root locus vs back-EMF term, {plant.name}")
        axis.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    fig.colorbar(sc, ax=ax2, label="log10(K_T K_B / R_a) [lb in s]")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
