"""Figures of the thread methods (kept out of the physics modules): Fig. 4 for the
elastic equilibrium, Figs. 3a-e for a collapse run. matplotlib is imported on first use."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._axisym import components, tensor


@eqx.filter_jit
def _stress(material, A):
    """Polymer stress components on a conformation field, compiled as one function."""
    return components(material.stress(tensor(A)))


def equilibrium_figure(result, path, *, every: int | None = None) -> None:
    """Fig. 4 of the paper: the deformed mesh (lines of constant eta in red, of constant xi in
    cyan) for the reference state and each converged requested G, mirrored about the axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    thread = result.thread
    R, Z = thread.reference()
    panels = [("reference", R, Z)] + [(f"G = {s.G:g}", s.r, s.z) for s in result.states]
    n_xi = R.shape[0]
    every = every or max(1, n_xi // 30)
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 1.9 * len(panels)), sharex=True,
                             squeeze=False)
    for ax, (title, r, z) in zip(axes[:, 0], panels):
        for sign in (1, -1):
            for j in range(r.shape[1]):
                ax.plot(z[:, j], sign * r[:, j], color="tab:red", lw=0.6)
            for i in range(0, n_xi, every):
                ax.plot(z[i], sign * r[i], color="c", lw=0.6)
        ax.set_aspect("equal")
        ax.set_ylabel("r")
        ax.set_title(title, fontsize=9)
    axes[-1, 0].set_xlabel("z")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def collapse_figures(run, material, out) -> list:
    """Fig. 3a (h_min against t) and Figs. 3b-e (the polymer stress components on the final
    shape); returns the paths written."""
    import matplotlib

    matplotlib.use("Agg")
    from pathlib import Path

    import matplotlib.pyplot as plt

    out = Path(out)
    H = run.history
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.plot(H["t"], H["h_min"])
    ax.set_xlabel("t")
    ax.set_ylabel("h_min")
    ax.set_title(f"{type(material).__name__}: {run.status}")
    fig.tight_layout()
    paths = [out / "h_min.png"]
    fig.savefig(paths[0], dpi=120)
    plt.close(fig)
    if run.scene.polymer and np.ndim(run.state().A) == 2:  # the slender-jet level
        st = run.state()
        S = np.asarray(_stress(material, jnp.asarray(st.A)))
        fig, ax = plt.subplots(figsize=(7, 3.5))
        for c, name in ((2, "zz"), (0, "rr")):
            ax.semilogy(st.z, np.abs(S[:, c]) + 1e-300, label=f"|sigma_p,{name}|")
        ax.set(xlabel="z", ylabel="polymer stress")
        ax.legend()
        fig.tight_layout()
        paths.append(out / "stress.png")
        fig.savefig(paths[1], dpi=120)
        plt.close(fig)
    elif run.scene.polymer:
        st = run.state()
        Zm, Rm = np.asarray(st.z), np.asarray(st.r)
        S = np.asarray(_stress(material, jnp.asarray(st.A)))
        fig, axes = plt.subplots(4, 1, figsize=(7, 8), sharex=True)
        for ax, c, name in zip(axes, (2, 1, 0, 3), ("zz", "zr", "rr", "thetatheta")):
            m = ax.pcolormesh(Zm, Rm, S[..., c], shading="gouraud", cmap="viridis")
            ax.set_aspect("equal")
            ax.set_ylabel("r")
            ax.set_title(f"sigma_p,{name}", fontsize=9)
            fig.colorbar(m, ax=ax, fraction=0.03)
        axes[-1].set_xlabel("z")
        fig.tight_layout()
        paths.append(out / "stress.png")
        fig.savefig(paths[1], dpi=120)
        plt.close(fig)
    return paths


def comparison_figure(state, run, path, *, every: int = 20) -> None:
    """Fig. 5 of the paper: the surface ``h(z)`` of the elastic equilibrium ``state`` (red
    dots, every ``every``-th Lagrangian point) over the final shape of a collapse ``run``
    (line), with their difference below (linear interpolation of the equilibrium)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = run.state()
    z, h = np.asarray(s.z[:, -1]), np.asarray(s.h)
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(7, 4.5), sharex=True,
                                 gridspec_kw={"height_ratios": [3, 1.4]})
    ax.plot(z, h, color="k", lw=1.2, label=f"method I at t = {float(run.history['t'][-1]):g}")
    ax.plot(state.z_surface[::every], state.h[::every], "o", color="tab:red", ms=3,
            label=f"elastic equilibrium, G = {state.G:g}")
    ax.set_ylabel("h")
    ax.legend(fontsize=8)
    bx.plot(z, h - np.interp(z, state.z_surface, state.h), color="tab:blue", lw=1)
    bx.set_ylabel("difference")
    bx.set_xlabel("z")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
