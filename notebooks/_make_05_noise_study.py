"""Generate notebooks/05_noise_study.ipynb with the shared builder, _build.py.

Run: ``.venv/bin/python notebooks/_make_05_noise_study.py``
"""

from _build import code, main, md

CELLS = [
    md(
        "# 05 · A small noise study with the sweep engine\n\n"
        "A sweep is a validated specification (`experiments.spec`); the engine "
        "(`experiments.engine.run`) draws every trial from `fold_in(fold_in(PRNGKey(seed), cell), "
        "trial)`, runs chunks of trials jit-compiled and vmapped, writes each chunk to a zarr "
        "store with a completion record (so an interrupted sweep resumes), and returns a labelled "
        "xarray dataset. OpenCV runs on exactly the same draws. Here: how the error of the hand-eye "
        "transform X grows as the rotation range of the poses shrinks, for hecal's Park-Martin "
        "and OpenCV's Park and Shah, at the seed rig's noise."
    ),
    code(
        "import tempfile\n"
        "import jax\n"
        "jax.config.update('jax_enable_x64', True)\n"
        "import numpy as np\n"
        "import matplotlib.pyplot as plt\n"
        "from experiments.spec import spec_from_dict\n"
        "from experiments.engine import run\n"
        "\n"
        "spec = spec_from_dict(dict(\n"
        "    name='nb05', seed=5, trials=16, chunk_size=16, design='grid',\n"
        "    methods=['park'], opencv=['park', 'shah'],\n"
        "    baseline=dict(rot_A=1e-4, trans_A=1e-4, rot_B=2e-3, trans_B=2.5e-4, n_poses=10,\n"
        "                  rot_range=0.35, trans_range=0.05),\n"
        "    sweep=dict(rot_range=[0.035, 0.087, 0.175, 0.35, 0.785]),\n"
        "))\n"
        "spec.cells()[:2]"
    ),
    code(
        "out = tempfile.mkdtemp() + '/nb05'\n"
        "ds = run(spec, out, progress=False)\n"
        "ds"
    ),
    md(
        "Run it again: every chunk has its completion record, so nothing is recomputed and the "
        "same numbers come back."
    ),
    code(
        "again = run(spec, out, progress=False)\n"
        "assert np.array_equal(again.rot_err_X.values, ds.rot_err_X.values, equal_nan=True)\n"
        "int(again.attrs['n_chunks_done'])"
    ),
    code(
        "x = np.rad2deg(ds.rot_range.values)\n"
        "fig, axes = plt.subplots(1, 2, figsize=(10, 4))\n"
        "for s in ds.solver.values:\n"
        "    e = ds.sel(stage='closed_form').sel({'solver': s})\n"
        "    axes[0].plot(x, np.rad2deg(np.sqrt((e.rot_err_X ** 2).mean('trial'))), 'o-', label=s)\n"
        "    axes[1].plot(x, 1e3 * np.sqrt((e.trans_err_X ** 2).mean('trial')), 'o-', label=s)\n"
        "axes[0].set_ylabel('RMS rotation error of X (deg)')\n"
        "axes[1].set_ylabel('RMS translation error of X (mm)')\n"
        "for ax in axes:\n"
        "    ax.set_xscale('log'); ax.set_yscale('log'); ax.set_xlabel('rotation range (deg)')\n"
        "    ax.grid(True, which='both', alpha=0.3)\n"
        "axes[0].legend();"
    ),
    md(
        "The error of X grows roughly as the inverse of the rotation range: small rotations "
        "between poses (the seed's small specimen workspace) make hand-eye calibration "
        "ill-conditioned. The full default study (`python -m experiments default`) adds every "
        "solver, maximum-likelihood refinement, the Cramer-Rao bound, the posterior and the "
        "dynamic identification, and writes the HTML report."
    ),
]


if __name__ == "__main__":
    main(__file__, CELLS)
